"""Inria 3DGS PLY writing: whole scenes or streamed block by block with bounded memory, always atomic.

Memory: the caller's blocks plus one ~16 MiB record buffer, whatever the scene size. The output is
binary little-endian float32, property order x y z [nx ny nz] f_dc_* f_rest_* opacity scale_* rot_* extra.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from qg_dist.scene.model import GaussianScene
from qg_dist.util.atomic import atomic_path


WRITE_CHUNK_BYTES = 16 << 20  # records are packed and written this many bytes at a time


def _rows(scene: GaussianScene, lo: int, hi: int) -> GaussianScene:
    """Rows lo:hi as views (no copy)."""
    return GaussianScene(
        positions=scene.positions[lo:hi], scales=scene.scales[lo:hi], quats=scene.quats[lo:hi],
        opacity=scene.opacity[lo:hi], sh=scene.sh[lo:hi],
        normals=None if scene.normals is None else scene.normals[lo:hi],
        extra={k: v[lo:hi] for k, v in scene.extra.items()},
    )


def inria_property_names(sh_degree: int, with_normals: bool, extra: tuple[str, ...] = ()) -> list[str]:
    k = (sh_degree + 1) ** 2 - 1
    names = ["x", "y", "z"]
    if with_normals:
        names += ["nx", "ny", "nz"]
    names += [f"f_dc_{i}" for i in range(3)]
    names += [f"f_rest_{i}" for i in range(3 * k)]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    return names + list(extra)


def ply_header(n: int, names: list[str]) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
    lines += [f"property float {p}" for p in names] + ["end_header"]
    return ("\n".join(lines) + "\n").encode("ascii")


def scene_to_records(scene: GaussianScene, names: list[str], lo: int = 0, hi: int | None = None,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Pack rows ``lo:hi`` of a scene into an [hi - lo] structured float32 array in PLY property order
    (into ``out[:hi - lo]`` when given, to reuse one buffer)."""
    hi = len(scene) if hi is None else hi
    if lo or hi != len(scene):
        scene = _rows(scene, lo, hi)
    n = len(scene)
    dtype = np.dtype([(p, "<f4") for p in names])
    rec = np.empty(n, dtype=dtype) if out is None else out[:n]
    cols = {"x": scene.positions[:, 0], "y": scene.positions[:, 1], "z": scene.positions[:, 2]}
    if scene.normals is not None:
        cols.update(nx=scene.normals[:, 0], ny=scene.normals[:, 1], nz=scene.normals[:, 2])
    for c in range(3):
        cols[f"f_dc_{c}"] = scene.sh[:, 0, c]
    k = scene.sh.shape[1] - 1
    for c in range(3):  # channel-major f_rest
        for j in range(k):
            cols[f"f_rest_{c * k + j}"] = scene.sh[:, 1 + j, c]
    cols["opacity"] = scene.opacity
    for i in range(3):
        cols[f"scale_{i}"] = scene.scales[:, i]
    for i in range(4):
        cols[f"rot_{i}"] = scene.quats[:, i]
    cols.update(scene.extra)
    for p in names:
        if p in cols:
            rec[p] = cols[p]
        elif p in ("nx", "ny", "nz"):
            rec[p] = 0.0
        else:
            raise ValueError(f"scene has no values for PLY property {p!r}")
    return rec


class PlyWriter:
    """Stream blocks of Gaussians into an Inria PLY of exactly ``n_vertices`` vertices.

    The file appears under ``path`` only when the context exits cleanly with every vertex written;
    on error or short write the temporary file is removed.

        with PlyWriter(path, n, sh_degree=0) as w:
            for block in blocks:
                w.write(block)
    """

    def __init__(self, path: str | os.PathLike, n_vertices: int, sh_degree: int, *, with_normals: bool = False,
                 extra: tuple[str, ...] = ()):
        self.path = Path(path)
        self.n = int(n_vertices)
        self.names = inria_property_names(sh_degree, with_normals, extra)
        self.sh_degree = sh_degree
        self.written = 0
        self._ctx = None
        self._fh = None
        self._dtype = np.dtype([(p, "<f4") for p in self.names])
        self._rows = max(1, WRITE_CHUNK_BYTES // self._dtype.itemsize)
        self._buf: np.ndarray | None = None

    def __enter__(self) -> "PlyWriter":
        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        self._fh = open(tmp, "wb")
        self._fh.write(ply_header(self.n, self.names))
        return self

    def write(self, block: GaussianScene) -> None:
        if block.sh_degree != self.sh_degree:
            raise ValueError(f"block has SH degree {block.sh_degree}, writer expects {self.sh_degree}")
        if self.written + len(block) > self.n:
            raise ValueError(f"more than the declared {self.n} vertices written")
        n = len(block)
        if self._buf is None and n:
            self._buf = np.empty(min(self._rows, max(n, self.n)), dtype=self._dtype)
        for lo in range(0, n, self._rows):
            hi = min(n, lo + self._rows)
            rec = scene_to_records(block, self.names, lo, hi, out=self._buf)
            self._fh.write(memoryview(rec.view(np.uint8)))
        self.written += n

    def __exit__(self, exc_type, exc, tb) -> bool:
        self._fh.close()
        self._buf = None
        short = exc_type is None and self.written != self.n
        if short:
            exc_type, exc = ValueError, ValueError(
                f"{self.path}: {self.written} vertices written, header declares {self.n}")
        self._ctx.__exit__(exc_type, exc, tb)  # renames on success, removes the temporary file otherwise
        if short:
            raise exc
        return False


def write_ply(path: str | os.PathLike, scene: GaussianScene) -> None:
    """Write a whole scene as an Inria PLY (binary little endian, float32), atomically."""
    extra = tuple(scene.extra)
    with PlyWriter(path, len(scene), scene.sh_degree, with_normals=scene.normals is not None, extra=extra) as w:
        w.write(scene)
