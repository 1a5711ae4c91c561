"""Inria 3DGS PLY reading: header parsing, whole-file loads and block streaming, in bounded memory.

The vertex data is read in chunks (``readinto`` a reusable buffer of ~8 MiB) straight into preallocated
column arrays, so loading an N-Gaussian file peaks at about its file size plus one chunk (a memory map
would count every touched page and reach ~2x while the columns are copied out).

Float32 little-endian files (what every 3DGS trainer writes) are copied bit for bit: NaN payloads,
subnormals and negative zeros survive a read -> ``write_ply`` round trip. Big-endian and other numeric
property types (double, int, ...) take the same path and are cast to float32; ASCII files are parsed
block by block (slower, same result).

Reference: http://paulbourke.net/dataformats/ply/ (format), graphdeco-inria/gaussian-splatting
``scene/gaussian_model.py`` (``load_ply`` / ``save_ply``: the property names and their meaning).
"""

from __future__ import annotations

import io
import itertools
import os
import re
from dataclasses import dataclass
from typing import BinaryIO, Iterator

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene

PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}
MAX_HEADER_BYTES = 1 << 20  # a header with every SH band is ~1.5 kB; anything this big is not a PLY
CHUNK_BYTES = 8 << 20  # read buffer of the streaming reader

_END_HEADER = re.compile(rb"(?:\r\n|\n|\r)end_header[ \t]*(?:\r\n|\n|\r)")

REQUIRED = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
            "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
NORMALS = ["nx", "ny", "nz"]
REST_COUNT_TO_DEGREE = {0: 0, 9: 1, 24: 2, 45: 3}


# ---------------------------------------------------------------------------------------------------------
# header
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[tuple[str, str], ...]  # (name, numpy type code like "f4"); list properties: "list"

    @property
    def has_lists(self) -> bool:
        return any(t == "list" for _, t in self.properties)

    def dtype(self, endian: str) -> np.dtype:
        return np.dtype([(n, endian + t) for n, t in self.properties])


@dataclass(frozen=True)
class PlyLayout:
    """What a PLY header says, before any Inria-specific interpretation."""

    format: str  # "ascii" | "binary_little_endian" | "binary_big_endian"
    elements: tuple[PlyElement, ...]
    data_offset: int  # byte offset of the first data byte (just after "end_header\n")
    comments: tuple[str, ...] = ()

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


@dataclass(frozen=True)
class PlyHeader:
    """An Inria 3DGS PLY header, checked: every required property is present."""

    path: str
    n_vertices: int
    property_names: tuple[str, ...]  # vertex properties in file order
    sh_degree: int
    has_normals: bool
    data_offset: int  # byte offset of the vertex data (after any element stored before it)
    format: str
    vertex_dtype: np.dtype  # one record as stored (binary) / float64 per property (ascii)
    extra: tuple[str, ...]  # vertex properties beyond the Inria set, in file order (kept as float32)

    @property
    def stride(self) -> int:  # bytes per vertex in a binary file
        return self.vertex_dtype.itemsize


def parse_ply_layout(path: str | os.PathLike, f: BinaryIO) -> PlyLayout:
    """Parse the header at the start of ``f``; QGInputError for anything malformed."""
    head = f.read(MAX_HEADER_BYTES)
    if not head:
        raise QGInputError(path, "empty file")
    if not (head.startswith(b"ply\n") or head.startswith(b"ply\r\n")):
        raise QGInputError(path, "not a PLY file (does not start with 'ply')")
    m = _END_HEADER.search(head)
    if m is None:
        raise QGInputError(path, "malformed PLY header: no 'end_header' line")
    data_offset = m.end()
    try:
        text = head[:m.start()].decode("ascii")
    except UnicodeDecodeError:
        raise QGInputError(path, "malformed PLY header: non-ASCII bytes") from None
    fmt = None
    elements: list[list] = []
    comments = []
    seen_names: set[str] = set()
    for lineno, raw in enumerate(text.replace("\r\n", "\n").replace("\r", "\n").split("\n")[1:], start=2):
        parts = raw.split()
        if not parts:
            continue
        key = parts[0]

        def bad(why: str):
            return QGInputError(path, f"malformed PLY header, line {lineno} ({raw.strip()!r}): {why}")

        if key in ("comment", "obj_info"):
            comments.append(raw.strip()[len(key):].strip())
        elif key == "format":
            if len(parts) != 3 or parts[1] not in PLY_FORMATS:
                raise bad(f"expected 'format <{'|'.join(PLY_FORMATS)}> 1.0'")
            if fmt is not None:
                raise bad("second 'format' line")
            fmt = parts[1]
        elif key == "element":
            if len(parts) != 3:
                raise bad("expected 'element <name> <count>'")
            try:
                count = int(parts[2])
            except ValueError:
                raise bad("element count is not an integer") from None
            if count < 0:
                raise bad("negative element count")
            if any(e[0] == parts[1] for e in elements):
                raise bad(f"second element named {parts[1]!r}")
            elements.append([parts[1], count, []])
            seen_names = set()
        elif key == "property":
            if not elements:
                raise bad("property before any element")
            if len(parts) == 5 and parts[1] == "list":
                if parts[2] not in PLY_TYPES or parts[3] not in PLY_TYPES:
                    raise bad("unknown list property type")
                name, typ = parts[4], "list"
            elif len(parts) == 3:
                if parts[1] not in PLY_TYPES:
                    raise bad(f"unknown property type {parts[1]!r}")
                name, typ = parts[2], PLY_TYPES[parts[1]]
            else:
                raise bad("expected 'property <type> <name>'")
            if name in seen_names:
                raise bad(f"duplicate property {name!r}")
            seen_names.add(name)
            elements[-1][2].append((name, typ))
        else:
            raise bad(f"unknown keyword {key!r}")
    if fmt is None:
        raise QGInputError(path, "malformed PLY header: no 'format' line")
    return PlyLayout(fmt, tuple(PlyElement(n, c, tuple(p)) for n, c, p in elements), data_offset,
                     tuple(comments))


def _open(path: str | os.PathLike) -> BinaryIO:
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise QGInputError(path, "file not found") from None
    except IsADirectoryError:
        raise QGInputError(path, "is a directory, not a scene file") from None
    except PermissionError:
        raise QGInputError(path, "permission denied") from None
    except OSError as exc:
        raise QGInputError(path, f"cannot open: {exc.strerror or exc}") from None


def _header_from_layout(path, layout: PlyLayout, f: BinaryIO) -> PlyHeader:
    vertex = layout.element("vertex")
    if vertex is None:
        raise QGInputError(path, "PLY file has no 'vertex' element")
    if vertex.has_lists:
        raise QGInputError(path, "PLY vertex element has list properties: not a 3DGS scene")
    names = [n for n, _ in vertex.properties]
    missing = [p for p in REQUIRED if p not in names]
    if missing:
        raise QGInputError(path, f"PLY file lacks required vertex properties: {', '.join(missing)}")
    n_rest = sum(1 for n in names if n.startswith("f_rest_"))
    if n_rest not in REST_COUNT_TO_DEGREE:
        raise QGInputError(path, f"PLY file has {n_rest} f_rest_* properties; expected 0, 9, 24 or 45")
    absent = [f"f_rest_{i}" for i in range(n_rest) if f"f_rest_{i}" not in names]
    if absent:
        raise QGInputError(path, f"PLY file lacks vertex properties: {', '.join(absent[:5])}")
    n_normals = sum(1 for n in NORMALS if n in names)
    if n_normals not in (0, 3):
        raise QGInputError(path, "PLY file has only some of nx, ny, nz")
    known = set(REQUIRED) | set(NORMALS) | {f"f_rest_{i}" for i in range(n_rest)}
    extra = tuple(n for n in names if n not in known)

    # skip the elements stored before the vertex element
    offset = layout.data_offset
    if layout.format == "ascii":
        dtype = np.dtype([(n, "<f8") for n in names])
        skip_lines = 0
        for e in layout.elements:
            if e.name == "vertex":
                break
            skip_lines += e.count
        if skip_lines:
            f.seek(offset)
            for _ in range(skip_lines):
                if not f.readline():
                    raise QGInputError(path, "truncated: file ends before the vertex data")
            offset = f.tell()
    else:
        endian = PLY_FORMATS[layout.format]
        dtype = vertex.dtype(endian)
        for e in layout.elements:
            if e.name == "vertex":
                break
            if e.has_lists:
                raise QGInputError(path, f"unsupported PLY: element {e.name!r} with list properties "
                                         "is stored before the vertex element")
            offset += e.count * e.dtype(endian).itemsize
    return PlyHeader(
        path=os.fspath(path), n_vertices=vertex.count, property_names=tuple(names),
        sh_degree=REST_COUNT_TO_DEGREE[n_rest], has_normals=n_normals == 3, data_offset=offset,
        format=layout.format, vertex_dtype=dtype, extra=extra,
    )


def read_ply_header(path: str | os.PathLike) -> PlyHeader:
    """Vertex count, property names, SH degree, normals present and data offset of an Inria PLY."""
    with _open(path) as f:
        layout = parse_ply_layout(path, f)
        if layout.element("chunk") is not None:
            raise QGInputError(path, "this is a compressed (SuperSplat) PLY, not an Inria PLY; "
                                     "use load_scene")
        return _header_from_layout(path, layout, f)


# ---------------------------------------------------------------------------------------------------------
# column copies
# ---------------------------------------------------------------------------------------------------------
def _fields_view(buf: np.ndarray, names: list[str], shape: tuple[int, ...]) -> np.ndarray | None:
    """A strided [rows, *shape] view of ``buf`` over the fields ``names`` (C order over ``shape``) when
    they are stored back to back with one type; None otherwise."""
    fields = buf.dtype.fields
    t0, off0 = fields[names[0]][:2]
    for i, n in enumerate(names):
        t, off = fields[n][:2]
        if t != t0 or off != off0 + i * t0.itemsize:
            return None
    inner = []
    step = t0.itemsize
    for s in reversed(shape):
        inner.append(step)
        step *= s
    raw = buf.view(np.uint8).reshape(len(buf), buf.dtype.itemsize)[:, off0:off0 + len(names) * t0.itemsize]
    return np.lib.stride_tricks.as_strided(
        raw.view(t0), shape=(len(buf), *shape), strides=(buf.dtype.itemsize, *reversed(inner)), writeable=False)


def _copy(dst: np.ndarray, buf: np.ndarray, names: list[str]) -> None:
    """dst[rows, *shape] <- the fields ``names`` of ``buf`` (C order over shape)."""
    view = _fields_view(buf, names, dst.shape[1:])
    if view is not None:
        dst[...] = view
        return
    flat_idx = np.ndindex(*dst.shape[1:])
    for n, idx in zip(names, flat_idx):
        dst[(slice(None), *idx)] = buf[n]


def _rest_names(k: int) -> list[str]:
    """f_rest names in the order of ``sh[:, 1:, :].transpose(0, 2, 1)`` ([3, K] channel-major)."""
    return [f"f_rest_{i}" for i in range(3 * k)]


def _empty_scene(n: int, hdr: PlyHeader) -> GaussianScene:
    ncoef = (hdr.sh_degree + 1) ** 2
    return GaussianScene(
        positions=np.empty((n, 3), np.float32), scales=np.empty((n, 3), np.float32),
        quats=np.empty((n, 4), np.float32), opacity=np.empty(n, np.float32),
        sh=np.empty((n, ncoef, 3), np.float32),
        normals=np.empty((n, 3), np.float32) if hdr.has_normals else None,
        extra={name: np.empty(n, np.float32) for name in hdr.extra},
    )


def _fill(scene: GaussianScene, lo: int, buf: np.ndarray, hdr: PlyHeader) -> None:
    hi = lo + len(buf)
    _copy(scene.positions[lo:hi], buf, ["x", "y", "z"])
    if scene.normals is not None:
        _copy(scene.normals[lo:hi], buf, NORMALS)
    _copy(scene.sh[lo:hi, 0, :], buf, ["f_dc_0", "f_dc_1", "f_dc_2"])
    k = scene.sh.shape[1] - 1
    if k:
        _copy(scene.sh[lo:hi, 1:, :].transpose(0, 2, 1), buf, _rest_names(k))
    scene.opacity[lo:hi] = buf["opacity"]
    _copy(scene.scales[lo:hi], buf, ["scale_0", "scale_1", "scale_2"])
    _copy(scene.quats[lo:hi], buf, ["rot_0", "rot_1", "rot_2", "rot_3"])
    for name, arr in scene.extra.items():
        arr[lo:hi] = buf[name]


# ---------------------------------------------------------------------------------------------------------
# record sources: binary chunks or parsed ascii lines
# ---------------------------------------------------------------------------------------------------------
def _check_size(path, hdr: PlyHeader) -> None:
    """Refuse a header that declares more vertices than the file can hold (before allocating them)."""
    size = os.path.getsize(path)
    if hdr.format == "ascii":  # every value takes at least two bytes ("0 " / "0\n")
        need = 2 * hdr.n_vertices * len(hdr.property_names)
        have = max(0, size - hdr.data_offset)
        if have < need:
            raise QGInputError(path, f"truncated: header declares {hdr.n_vertices} vertices but the file holds "
                                     f"only {have} bytes of ASCII vertex data")
        return
    need = hdr.n_vertices * hdr.stride
    have = max(0, size - hdr.data_offset)
    if have < need:
        raise QGInputError(path, f"truncated: header declares {hdr.n_vertices} vertices ({need} bytes) but the "
                                 f"file holds {have} bytes of vertex data ({have // max(hdr.stride, 1)} vertices)")


def _records(path, f: BinaryIO, hdr: PlyHeader, block_rows: int) -> Iterator[tuple[int, np.ndarray]]:
    """Yield (start, records) for consecutive row blocks; ``records`` is reused between yields."""
    n = hdr.n_vertices
    f.seek(hdr.data_offset)
    if hdr.format != "ascii":
        buf = np.empty(min(block_rows, max(n, 1)), dtype=hdr.vertex_dtype)
        for lo in range(0, n, block_rows):
            rows = min(block_rows, n - lo)
            view = buf[:rows]
            mv = memoryview(view.view(np.uint8))
            got = 0
            while got < len(mv):
                r = f.readinto(mv[got:])
                if not r:
                    raise QGInputError(path, f"truncated: file ends at vertex {lo + got // hdr.stride} of "
                                             f"{n} declared in the header")
                got += r
            yield lo, view
        return
    text = io.TextIOWrapper(f, encoding="ascii", errors="replace", newline=None)
    nprop = len(hdr.property_names)
    for lo in range(0, n, block_rows):
        rows = min(block_rows, n - lo)
        lines = list(itertools.islice(text, rows))
        if len(lines) < rows:
            raise QGInputError(path, f"truncated: header declares {n} vertices, the file holds {lo + len(lines)}")
        tokens = " ".join(lines).split()
        if len(tokens) != rows * nprop:
            raise QGInputError(path, f"malformed ASCII PLY: vertices {lo}..{lo + rows - 1} do not hold "
                                     f"{nprop} values each")
        try:
            vals = np.array(tokens, dtype=np.float64)
        except ValueError:
            raise QGInputError(path, f"malformed ASCII PLY: non-numeric value among vertices {lo}..{lo + rows - 1}"
                               ) from None
        yield lo, vals.reshape(rows, nprop).view(hdr.vertex_dtype).reshape(rows)
    text.detach()


def _block_rows(hdr: PlyHeader, block_size: int | None = None) -> int:
    if block_size is not None:
        return max(1, int(block_size))
    return max(1, CHUNK_BYTES // max(hdr.stride, 1))


# ---------------------------------------------------------------------------------------------------------
# public API
# ---------------------------------------------------------------------------------------------------------
def read_ply(path: str | os.PathLike, *, header: PlyHeader | None = None) -> GaussianScene:
    """Load an Inria 3DGS PLY (no validation; see ``qg_dist.scene.io.load_scene``).

    Notes: memory is the scene's columns (= the vertex data size for float32 files) plus one ~8 MiB read
    buffer; time is one sequential read plus one strided copy per column group.
    """
    with _open(path) as f:
        if header is None:
            layout = parse_ply_layout(path, f)
            header = _header_from_layout(path, layout, f)
        _check_size(path, header)
        scene = _empty_scene(header.n_vertices, header)
        try:
            for lo, buf in _records(path, f, header, _block_rows(header)):
                _fill(scene, lo, buf, header)
        except OSError as exc:
            raise QGInputError(path, f"read error: {exc.strerror or exc}") from None
    return scene


def iter_ply_blocks(path: str | os.PathLike, block_size: int) -> Iterator[tuple[int, GaussianScene]]:
    """Stream an Inria PLY as (start index, block of at most ``block_size`` Gaussians), in file order.

    Each block owns its arrays (safe to keep); memory is one block plus its read buffer.
    """
    if block_size < 1:
        raise ValueError(f"block_size must be >= 1, got {block_size}")
    with _open(path) as f:
        layout = parse_ply_layout(path, f)
        if layout.element("chunk") is not None:
            raise QGInputError(path, "this is a compressed (SuperSplat) PLY, not an Inria PLY")
        hdr = _header_from_layout(path, layout, f)
        _check_size(path, hdr)
        try:
            for lo, buf in _records(path, f, hdr, int(block_size)):
                block = _empty_scene(len(buf), hdr)
                _fill(block, 0, buf, hdr)
                yield lo, block
        except OSError as exc:
            raise QGInputError(path, f"read error: {exc.strerror or exc}") from None
