"""Scene files in and out: one entry point for every format, chosen by content first, extension second.

    scene = load_scene("garden.ply")          # Inria PLY, compressed PLY, .splat or .spz
    save_scene("out.splat", scene)            # .ply (lossless) / .splat / .spz (lossy)
    for start, block in iter_scene_blocks("city.ply", 1 << 20): ...   # streaming import

Every problem with a user's file raises ``QGInputError(path, problem)``: missing file, empty file,
unknown format, malformed header, truncated data, missing properties, NaN/inf values, zero quaternions.
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene


@dataclass(frozen=True)
class SceneFormat:
    name: str  # what sniff_format returns
    suffix: str
    description: str
    writable: bool

    def __str__(self) -> str:
        return f"{self.suffix} ({self.description}{'' if self.writable else ', read only'})"


SCENE_FORMATS: list[SceneFormat] = [
    SceneFormat("ply", ".ply", "Inria 3DGS PLY, lossless", True),
    SceneFormat("compressed_ply", ".compressed.ply", "SuperSplat/PlayCanvas compressed PLY", False),
    SceneFormat("splat", ".splat", "antimatter15 splat, DC colour only", True),
    SceneFormat("spz", ".spz", "Niantic SPZ", True),
]
_SUFFIXES = ", ".join(f.suffix for f in SCENE_FORMATS)


def _stat(path: Path) -> int:
    try:
        st = path.stat()
    except FileNotFoundError:
        raise QGInputError(path, "file not found") from None
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror or exc}") from None
    if path.is_dir():
        raise QGInputError(path, "is a directory, not a scene file")
    if st.st_size == 0:
        raise QGInputError(path, "empty file")
    return st.st_size


def sniff_format(path: str | os.PathLike) -> str:
    """'ply', 'compressed_ply', 'splat' or 'spz', from the file's first bytes (and its extension for .splat,
    which has no magic number)."""
    path = Path(path)
    _stat(path)
    try:
        with open(path, "rb") as f:
            head = f.read(1 << 16)
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror or exc}") from None
    if head.startswith(b"ply\n") or head.startswith(b"ply\r\n"):
        # the chunk element sits in the header, which fits in the first 64 KiB for any real file
        text = head.split(b"end_header", 1)[0]
        return "compressed_ply" if b"\nelement chunk " in text.replace(b"\r", b"\n") else "ply"
    if head[:2] == b"\x1f\x8b" or (len(head) >= 4 and struct.unpack_from("<I", head)[0] == 0x5053474E):
        return "spz"
    suffix = path.suffix.lower()
    if suffix == ".splat":
        return "splat"
    if suffix == ".ply":
        raise QGInputError(path, "not a PLY file (does not start with 'ply')")
    if suffix == ".spz":
        raise QGInputError(path, "not an SPZ file (neither gzip nor NGSP magic)")
    raise QGInputError(path, f"unknown scene format (expected {_SUFFIXES})")


def load_scene(path: str | os.PathLike, *, validate: bool = True) -> GaussianScene:
    """Load a 3DGS scene in any supported format, in the PLY conventions of ``GaussianScene``.

    ``validate`` (default) rejects NaN/inf values and zero quaternions (``validate.validate_scene``).
    Notes: an Inria PLY loads in about its file size of memory (chunked reads into the final columns);
    the compressed formats hold the scene plus one decode block (SPZ: plus the inflated file)."""
    fmt = sniff_format(path)
    if fmt == "ply":
        from qg_dist.scene.ply_read import read_ply
        scene = read_ply(path)
    elif fmt == "compressed_ply":
        from qg_dist.scene.compressed_ply import read_compressed_ply
        scene = read_compressed_ply(path)
    elif fmt == "splat":
        from qg_dist.scene.splat import read_splat
        scene = read_splat(path)
    else:
        from qg_dist.scene.spz import read_spz
        scene = read_spz(path)
    if validate:
        from qg_dist.scene.validate import validate_scene
        validate_scene(scene, path)
    return scene


def iter_scene_blocks(path: str | os.PathLike, block_size: int, *, validate: bool = True
                      ) -> Iterator[tuple[int, GaussianScene]]:
    """Stream (start index, block) in file order with memory bounded by ``block_size`` (Inria PLY,
    compressed PLY, .splat); SPZ is decoded whole, then sliced."""
    fmt = sniff_format(path)
    if fmt == "ply":
        from qg_dist.scene.ply_read import iter_ply_blocks as it
    elif fmt == "compressed_ply":
        from qg_dist.scene.compressed_ply import iter_compressed_ply_blocks as it
    elif fmt == "splat":
        from qg_dist.scene.splat import iter_splat_blocks as it
    else:
        def it(p, b):
            from qg_dist.scene.spz import read_spz
            whole = read_spz(p)
            for lo in range(0, len(whole), b):
                yield lo, whole.subset(slice(lo, lo + b))
    from qg_dist.scene.validate import validate_scene

    for lo, block in it(path, block_size):
        if validate:
            validate_scene(block, path, first_index=lo)
        yield lo, block


def save_scene(path: str | os.PathLike, scene: GaussianScene) -> None:
    """Write ``scene`` atomically; the format follows the extension (.ply lossless, .splat, .spz lossy)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".ply":
        from qg_dist.scene.ply_write import write_ply
        write_ply(path, scene)
    elif suffix == ".splat":
        from qg_dist.scene.splat import write_splat
        write_splat(path, scene)
    elif suffix == ".spz":
        from qg_dist.scene.spz import write_spz
        write_spz(path, scene)
    else:
        writable = ", ".join(f.suffix for f in SCENE_FORMATS if f.writable)
        raise QGInputError(path, f"cannot write scene format {suffix or '(no extension)'!r} (expected {writable})")
