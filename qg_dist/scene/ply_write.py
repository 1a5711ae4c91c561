"""Inria 3DGS PLY writing: whole scenes or streamed block by block with bounded memory, always atomic."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from qg_dist.scene.model import GaussianScene
from qg_dist.util.atomic import atomic_path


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


def scene_to_records(scene: GaussianScene, names: list[str]) -> np.ndarray:
    """Pack a scene into an [N] structured float32 array in PLY property order."""
    n = len(scene)
    rec = np.empty(n, dtype=np.dtype([(p, "<f4") for p in names]))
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
        scene_to_records(block, self.names).tofile(self._fh)
        self.written += len(block)

    def __exit__(self, exc_type, exc, tb) -> bool:
        self._fh.close()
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
