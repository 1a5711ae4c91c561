"""SuperSplat / PlayCanvas compressed PLY (``*.compressed.ply``): decoded block by block with numpy.

Layout: ``element chunk`` (one per 256 splats: min/max of position and log-scale, optionally of colour, as
float32), ``element vertex`` with four uint32 per splat, optional ``element sh`` (9/24/45 uint8 f_rest_*).

- packed_position / packed_scale: 11-10-11 bit unorms (x << 21 | y << 11 | z), lerped between the chunk's
  min and max (scales are log scales, like the Inria PLY).
- packed_rotation: "smallest three": 2-bit index of the dropped largest component (<< 30), then three
  10-bit values a, b, c, each (unorm - 0.5) * sqrt(2); the largest is sqrt(1 - a^2 - b^2 - c^2). The
  components are in rot_0..rot_3 (w x y z) order.
- packed_color: RGBA 8-8-8-8 (r << 24); RGB lerped in the chunk's colour range (when the chunk has one),
  f_dc = (rgb - 0.5) / C0; opacity = logit(A), with A = 0 / 1 clamped as in ``splat.alpha_to_logit``.
- sh: byte b -> ((b == 0 ? 0 : b == 255 ? 1 : (b + 0.5) / 256) - 0.5) * 8, channel-major like f_rest.

Arithmetic is float64 then rounded to float32, which reproduces PlayCanvas's own JavaScript decoder
(playcanvas/splat-transform ``decompress-ply``). gsply's numba decoder (float32, fastmath) agrees to
~1e-6; we decode ourselves for exact errors on bad files, 12-property chunks (no colour range) and streaming.
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import SH_C0, GaussianScene
from qg_dist.scene.ply_read import PLY_FORMATS, PlyLayout, _open, parse_ply_layout
from qg_dist.scene.splat import alpha_to_logit

CHUNK = 256
CHUNK_PROPS = ["min_x", "min_y", "min_z", "max_x", "max_y", "max_z",
               "min_scale_x", "min_scale_y", "min_scale_z", "max_scale_x", "max_scale_y", "max_scale_z"]
COLOR_PROPS = ["min_r", "min_g", "min_b", "max_r", "max_g", "max_b"]
VERTEX_PROPS = ["packed_position", "packed_rotation", "packed_scale", "packed_color"]
BLOCK_ROWS = 1 << 18


class _Plan:
    """Where everything is in the file, checked against its size."""

    def __init__(self, path, layout: PlyLayout):
        self.path = path
        if layout.format == "ascii":
            raise QGInputError(path, "compressed PLY must be binary, this one is ascii")
        endian = PLY_FORMATS[layout.format]
        chunk, vertex, sh = layout.element("chunk"), layout.element("vertex"), layout.element("sh")
        if chunk is None:
            raise QGInputError(path, "not a compressed PLY (no 'chunk' element)")
        if vertex is None:
            raise QGInputError(path, "compressed PLY has no 'vertex' element")
        cnames = [n for n, _ in chunk.properties]
        missing = [p for p in CHUNK_PROPS if p not in cnames]
        if missing:
            raise QGInputError(path, f"compressed PLY chunk element lacks: {', '.join(missing)}")
        self.has_color = all(p in cnames for p in COLOR_PROPS)
        vnames = [n for n, _ in vertex.properties]
        missing = [p for p in VERTEX_PROPS if p not in vnames]
        if missing:
            raise QGInputError(path, f"compressed PLY vertex element lacks: {', '.join(missing)}")
        wrong = [n for n, t in vertex.properties if n in VERTEX_PROPS and t not in ("u4", "i4")]
        wrong += [n for n, t in chunk.properties if n in CHUNK_PROPS + COLOR_PROPS and t != "f4"]
        if wrong:
            raise QGInputError(path, f"compressed PLY properties of the wrong type: {', '.join(wrong)}")
        self.n = vertex.count
        if chunk.count != -(-self.n // CHUNK):
            raise QGInputError(path, f"compressed PLY has {chunk.count} chunks for {self.n} splats "
                                     f"(expected {-(-self.n // CHUNK)})")
        self.sh_k = 0
        if sh is not None:
            if sh.count != self.n:
                raise QGInputError(path, f"compressed PLY sh element has {sh.count} rows for {self.n} splats")
            names = [n for n, _ in sh.properties]
            if len(names) not in (9, 24, 45) or names != [f"f_rest_{i}" for i in range(len(names))] \
                    or any(t != "u1" for _, t in sh.properties):
                raise QGInputError(path, "compressed PLY sh element must hold 9, 24 or 45 uint8 f_rest_*")
            self.sh_k = len(names) // 3
        offset = layout.data_offset
        self.offsets: dict[str, int] = {}
        self.dtypes: dict[str, np.dtype] = {}
        for e in layout.elements:
            if e.has_lists:
                raise QGInputError(path, f"unsupported compressed PLY: element {e.name!r} has list properties")
            self.offsets[e.name] = offset
            self.dtypes[e.name] = e.dtype(endian)
            offset += e.count * self.dtypes[e.name].itemsize
        size = os.path.getsize(path)
        if size < offset:
            raise QGInputError(path, f"truncated: the header declares {offset} bytes of data but the file "
                                     f"holds {size} (compressed PLY, {self.n} splats)")
        self.n_chunks = chunk.count

    @property
    def sh_degree(self) -> int:
        return {0: 0, 3: 1, 8: 2, 15: 3}[self.sh_k]


def _unorm(v: np.ndarray, shift: int, bits: int) -> np.ndarray:
    mask = (1 << bits) - 1
    return ((v >> np.uint32(shift)) & np.uint32(mask)).astype(np.float64) / mask


def _lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    return a * (1.0 - t) + b * t


def _unpack_111011(v: np.ndarray) -> np.ndarray:  # [R] uint32 -> [R, 3] float64 in [0, 1]
    return np.stack([_unorm(v, 21, 11), _unorm(v, 11, 10), _unorm(v, 0, 11)], axis=1)


def unpack_rotation(v: np.ndarray) -> np.ndarray:
    """[R] uint32 smallest-three -> [R, 4] float64 (rot_0..rot_3 order)."""
    norm = np.sqrt(2.0)
    abc = np.stack([_unorm(v, 20, 10), _unorm(v, 10, 10), _unorm(v, 0, 10)], axis=1)
    abc = (abc - 0.5) * norm
    m = np.sqrt(np.maximum(0.0, 1.0 - (abc * abc).sum(axis=1)))
    which = (v >> np.uint32(30)).astype(np.int64)
    q = np.empty((len(v), 4), np.float64)
    rows = np.arange(len(v))
    # the three stored values fill the slots other than `which`, in order
    slot = np.arange(4)[None, :]
    src = slot - (slot > which[:, None])  # slot j takes abc[j] before `which`, abc[j - 1] after it
    q[:] = np.take_along_axis(abc, np.clip(src, 0, 2), axis=1)
    q[rows, which] = m
    return q


def _sh_unpack(b: np.ndarray) -> np.ndarray:
    n = np.where(b == 0, 0.0, np.where(b == 255, 1.0, (b.astype(np.float64) + 0.5) / 256.0))
    return (n - 0.5) * 8.0


def _read_rows(f, path, offset: int, dtype: np.dtype, lo: int, rows: int) -> np.ndarray:
    f.seek(offset + lo * dtype.itemsize)
    a = np.fromfile(f, dtype=dtype, count=rows)
    if len(a) != rows:
        raise QGInputError(path, "truncated: file ends inside the compressed PLY data")
    return a


def _decode_into(scene: GaussianScene, at: int, lo: int, vert: np.ndarray, chunks: np.ndarray,
                 sh: np.ndarray | None, plan: _Plan) -> None:
    rows = len(vert)
    ci = (lo + np.arange(rows)) // CHUNK
    c = chunks[ci]
    sl = slice(at, at + rows)

    def col(rec, name):
        return rec[name].astype(np.float64)

    t = _unpack_111011(vert["packed_position"].astype(np.uint32))
    lo3 = np.stack([col(c, "min_x"), col(c, "min_y"), col(c, "min_z")], axis=1)
    hi3 = np.stack([col(c, "max_x"), col(c, "max_y"), col(c, "max_z")], axis=1)
    scene.positions[sl] = _lerp(lo3, hi3, t)
    t = _unpack_111011(vert["packed_scale"].astype(np.uint32))
    lo3 = np.stack([col(c, "min_scale_x"), col(c, "min_scale_y"), col(c, "min_scale_z")], axis=1)
    hi3 = np.stack([col(c, "max_scale_x"), col(c, "max_scale_y"), col(c, "max_scale_z")], axis=1)
    scene.scales[sl] = _lerp(lo3, hi3, t)
    scene.quats[sl] = unpack_rotation(vert["packed_rotation"].astype(np.uint32))
    pc = vert["packed_color"].astype(np.uint32)
    rgb = np.stack([_unorm(pc, 24, 8), _unorm(pc, 16, 8), _unorm(pc, 8, 8)], axis=1)
    if plan.has_color:
        lo3 = np.stack([col(c, "min_r"), col(c, "min_g"), col(c, "min_b")], axis=1)
        hi3 = np.stack([col(c, "max_r"), col(c, "max_g"), col(c, "max_b")], axis=1)
        rgb = _lerp(lo3, hi3, rgb)
    scene.sh[sl, 0, :] = (rgb - 0.5) / SH_C0
    scene.opacity[sl] = alpha_to_logit(_unorm(pc, 0, 8))
    if sh is not None:
        k = plan.sh_k
        vals = _sh_unpack(sh.view(np.uint8).reshape(rows, 3 * k))  # [R, 3K] channel-major
        scene.sh[sl, 1:, :] = vals.reshape(rows, 3, k).transpose(0, 2, 1)


def _empty(n: int, sh_degree: int) -> GaussianScene:
    return GaussianScene(positions=np.empty((n, 3), np.float32), scales=np.empty((n, 3), np.float32),
                         quats=np.empty((n, 4), np.float32), opacity=np.empty(n, np.float32),
                         sh=np.empty((n, (sh_degree + 1) ** 2, 3), np.float32))


def _blocks(path, block_size: int) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray | None, _Plan]]:
    with _open(path) as f:
        layout = parse_ply_layout(path, f)
        if layout.element("chunk") is None:
            raise QGInputError(path, "not a compressed PLY (no 'chunk' element)")
        plan = _Plan(path, layout)
        try:
            chunks = _read_rows(f, path, plan.offsets["chunk"], plan.dtypes["chunk"], 0, plan.n_chunks)
            for lo in range(0, plan.n, block_size):
                rows = min(block_size, plan.n - lo)
                vert = _read_rows(f, path, plan.offsets["vertex"], plan.dtypes["vertex"], lo, rows)
                sh = None
                if plan.sh_k:
                    sh = _read_rows(f, path, plan.offsets["sh"], plan.dtypes["sh"], lo, rows)
                yield lo, vert, chunks, sh, plan
        except OSError as exc:
            raise QGInputError(path, f"read error: {exc.strerror or exc}") from None


def compressed_header(path: str | os.PathLike) -> tuple[int, int]:
    """(splat count, SH degree) of a compressed PLY, checked against the file size."""
    with _open(path) as f:
        plan = _Plan(path, parse_ply_layout(path, f))
    return plan.n, plan.sh_degree


def read_compressed_ply(path: str | os.PathLike) -> GaussianScene:
    """Decode a whole compressed PLY (memory: the scene plus one block of float64 temporaries)."""
    n, degree = compressed_header(path)
    scene = _empty(n, degree)
    for lo, vert, chunks, sh, plan in _blocks(path, BLOCK_ROWS):
        _decode_into(scene, lo, lo, vert, chunks, sh, plan)
    return scene


def iter_compressed_ply_blocks(path: str | os.PathLike, block_size: int) -> Iterator[tuple[int, GaussianScene]]:
    """Stream a compressed PLY as (start index, block) in file order."""
    if block_size < 1:
        raise ValueError(f"block_size must be >= 1, got {block_size}")
    for lo, vert, chunks, sh, plan in _blocks(path, int(block_size)):
        block = _empty(len(vert), plan.sh_degree)
        _decode_into(block, 0, lo, vert, chunks, sh, plan)
        yield lo, block
