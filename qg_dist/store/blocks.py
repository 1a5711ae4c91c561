"""What an import reads: the scene (a file, or a scene in memory) as blocks in file order, and its labels.

Both pickle small (a path, or the arrays of an in-memory scene) so Ray tasks can reopen them, and both
carry a *fingerprint* (path, size, mtime; or a checksum of the arrays) that decides whether an interrupted
import of the same inputs may be resumed.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterator

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene


def file_fingerprint(path: str) -> dict:
    st = os.stat(path)
    return {"path": os.path.abspath(path), "size": int(st.st_size), "mtime_ns": int(st.st_mtime_ns)}


def _crc(arrays) -> int:
    c = 0
    for a in arrays:
        c = zlib.crc32(np.ascontiguousarray(a).view(np.uint8).reshape(-1), c)
    return c


class SceneBlocks:
    """The scene, as blocks in file order. ``n`` is known up front for PLY (header) and in-memory scenes,
    else None until a pass has counted it."""

    def __init__(self, source: str | os.PathLike | GaussianScene, block_size: int):
        if block_size < 1:
            raise QGInputError(None, f"block size must be >= 1, got {block_size}")
        self.block_size = int(block_size)
        if isinstance(source, GaussianScene):
            self.scene, self.path = source, None
            self.n = len(source)
            self.fingerprint = {"memory_crc32": _crc([source.positions, source.scales, source.quats,
                                                      source.opacity, source.sh]), "n": self.n}
            return
        from qg_dist.scene.io import sniff_format

        self.scene, self.path = None, os.path.abspath(os.fspath(source))  # absolute: Ray workers read it too
        fmt = sniff_format(self.path)  # QGInputError for a missing / unknown file
        self.n = None
        if fmt == "ply":
            from qg_dist.scene.ply_read import read_ply_header

            self.n = int(read_ply_header(self.path).n_vertices)
        self.fingerprint = file_fingerprint(self.path)

    def blocks(self, *, validate: bool = True) -> Iterator[tuple[int, GaussianScene]]:
        """(first source row, block) in file order. ``validate`` (NaN / inf / zero quaternions) is needed
        once per import: later passes check the fingerprint instead (``check_unchanged``)."""
        if self.scene is not None:
            from qg_dist.scene.validate import validate_scene

            for lo in range(0, len(self.scene), self.block_size):
                block = self.scene.subset(slice(lo, lo + self.block_size))
                if validate:
                    validate_scene(block, None, first_index=lo)
                yield lo, block
            return
        from qg_dist.scene.io import iter_scene_blocks

        yield from iter_scene_blocks(self.path, self.block_size, validate=validate)

    def check_unchanged(self) -> None:
        if self.path is not None and file_fingerprint(self.path) != self.fingerprint:
            raise QGInputError(self.path, "the scene changed during the import (size or modification time)")


class LabelSource:
    """Per-Gaussian int32 instance labels: a .npy path (read a block at a time with plain file reads: a
    memory map would leave every page it touched resident, 4 bytes per Gaussian by the end of a pass) or
    an array."""

    def __init__(self, labels: str | os.PathLike | np.ndarray):
        if isinstance(labels, (str, os.PathLike)):
            from qg_dist.scene.labels import read_labels

            path = os.path.abspath(os.fspath(labels))
            arr = read_labels(path, mmap=True)  # checks the file; only its header is read
            self.where, self.fingerprint = path, file_fingerprint(path)
            self.shape, self.dtype = arr.shape, arr.dtype
            self.offset = None if arr.ndim != 1 or arr.dtype.kind not in "iu" else _npy_data_offset(path)
            del arr
            self.arr = None
        else:
            self.arr = np.asarray(labels)
            self.where, self.fingerprint = None, {"memory_crc32": _crc([self.arr]), "n": int(self.arr.size)}
            self.shape, self.dtype = self.arr.shape, self.arr.dtype
        if len(self.shape) != 1 or not np.issubdtype(self.dtype, np.integer):
            raise QGInputError(self.where, f"labels must be a 1-D integer array, got {self.dtype} {self.shape}")

    def check(self, n: int) -> None:
        if self.shape[0] != n:
            raise QGInputError(self.where, f"{self.shape[0]} labels for a scene of {n} Gaussians")

    def _read(self, lo: int, hi: int) -> np.ndarray:
        if self.arr is not None:
            return np.asarray(self.arr[lo:hi])
        hi = min(hi, self.shape[0])
        if hi <= lo:
            return np.zeros(0, self.dtype)
        size = self.dtype.itemsize
        with open(self.where, "rb") as f:
            f.seek(self.offset + lo * size)
            return np.frombuffer(f.read((hi - lo) * size), self.dtype)

    def block(self, lo: int, hi: int) -> np.ndarray:
        b = self._read(lo, hi)
        if b.size and (b.min() < -1 or b.max() > np.iinfo(np.int32).max):
            raise QGInputError(self.where, "labels must be -1 (background) or a non-negative int32 id")
        return b.astype(np.int32)


def _npy_data_offset(path: str) -> int:
    """Byte offset of the data of a (C-order) .npy file."""
    with open(path, "rb") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        _shape, fortran, _dtype = read(f)
        if fortran:
            raise QGInputError(path, "labels must be a C-order .npy array")
        return f.tell()
