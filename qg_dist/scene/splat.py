"""antimatter15 ``.splat``: 32 bytes per Gaussian, no header.

Record layout (little endian): position 3 x float32 | scale 3 x float32 (*linear*, i.e. exp of the PLY's
log scale) | RGBA 4 x uint8 | rotation 4 x uint8.

- RGB = 255 * (0.5 + C0 * f_dc), clamped to [0, 255]: only the DC colour survives (higher SH bands are
  dropped on write) and f_dc outside +-0.5/C0 (~ +-1.77) is clamped.
- A = 255 * sigmoid(opacity). Bytes 0 and 255 read back as alpha 0.25/255 and 1 - 0.25/255 so the logit
  stays finite (both are below the renderer's 1/255 cut-off / above its 0.99 clamp, as intended).
- rotation = round(q / |q| * 128 + 128) clamped to [0, 255], in w x y z order; read as (b - 128) / 128.

Positions and linear scales round-trip exactly; colours and opacity to 1/255, quaternions to ~1/128.
The file order is kept (ids index it); unlike antimatter15's converter we never sort by size.

Reference: github.com/antimatter15/splat (convert.py, main.js).
"""

from __future__ import annotations

import os
from typing import Iterator

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import SH_C0, GaussianScene
from qg_dist.util.atomic import atomic_path

RECORD = np.dtype([("pos", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rot", "u1", 4)])
assert RECORD.itemsize == 32
ALPHA_EPS = 0.25 / 255.0  # 8-bit alpha 0 / 255 decode to this / 1 - this (finite logits)
BLOCK_ROWS = 1 << 20  # 32 MiB per read / write block


def alpha_to_logit(alpha: np.ndarray) -> np.ndarray:
    """float32 logit of an 8-bit-derived alpha, clamped to [ALPHA_EPS, 1 - ALPHA_EPS]."""
    a = np.clip(np.asarray(alpha, np.float64), ALPHA_EPS, 1.0 - ALPHA_EPS)
    return np.log(a / (1.0 - a)).astype(np.float32)


def _empty(n: int) -> GaussianScene:
    return GaussianScene(positions=np.empty((n, 3), np.float32), scales=np.empty((n, 3), np.float32),
                         quats=np.empty((n, 4), np.float32), opacity=np.empty(n, np.float32),
                         sh=np.empty((n, 1, 3), np.float32))


def decode_into(rec: np.ndarray, scene: GaussianScene, lo: int = 0) -> None:
    """Decode [R] RECORD rows into rows lo:lo+R of ``scene`` (SH degree 0)."""
    hi = lo + len(rec)
    rgba = rec["rgba"].astype(np.float64) / 255.0
    scene.sh[lo:hi, 0, :] = (rgba[:, :3] - 0.5) / SH_C0
    scene.positions[lo:hi] = rec["pos"]
    with np.errstate(divide="ignore", invalid="ignore"):  # zero / negative scales: validation reports them
        scene.scales[lo:hi] = np.log(rec["scale"].astype(np.float64))
    scene.quats[lo:hi] = (rec["rot"].astype(np.float32) - 128.0) / 128.0
    scene.opacity[lo:hi] = alpha_to_logit(rgba[:, 3])


def decode_records(rec: np.ndarray) -> GaussianScene:
    """[N] RECORD array -> GaussianScene (SH degree 0)."""
    scene = _empty(len(rec))
    decode_into(rec, scene)
    return scene


def encode_records(scene: GaussianScene, lo: int = 0, hi: int | None = None) -> np.ndarray:
    """Rows lo:hi of a scene -> [hi - lo] RECORD array."""
    hi = len(scene) if hi is None else hi
    rec = np.empty(hi - lo, RECORD)
    rec["pos"] = scene.positions[lo:hi]
    with np.errstate(over="ignore"):
        rec["scale"] = np.exp(scene.scales[lo:hi].astype(np.float64)).astype(np.float32)
    rgb = 0.5 + SH_C0 * scene.sh[lo:hi, 0, :].astype(np.float64)
    with np.errstate(over="ignore"):
        alpha = 1.0 / (1.0 + np.exp(-scene.opacity[lo:hi].astype(np.float64)))
    rgba = np.concatenate([rgb, alpha[:, None]], axis=1)
    rec["rgba"] = np.clip(np.rint(np.nan_to_num(rgba * 255.0)), 0, 255).astype(np.uint8)
    q = scene.quats[lo:hi].astype(np.float64)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.where(norm > 0, q / norm, 0.0)
    rec["rot"] = np.clip(np.rint(q * 128.0 + 128.0), 0, 255).astype(np.uint8)
    return rec


def _splat_count(path) -> int:
    try:
        size = os.path.getsize(path)
    except FileNotFoundError:
        raise QGInputError(path, "file not found") from None
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror or exc}") from None
    if size == 0:
        raise QGInputError(path, "empty file")
    if size % RECORD.itemsize:
        raise QGInputError(path, f"truncated or not a .splat file: {size} bytes is not a whole number of "
                                 f"{RECORD.itemsize}-byte records")
    return size // RECORD.itemsize


def _iter_records(path, block_size: int) -> Iterator[tuple[int, np.ndarray]]:
    n = _splat_count(path)
    try:
        with open(path, "rb") as f:
            for lo in range(0, n, block_size):
                rows = min(block_size, n - lo)
                rec = np.fromfile(f, dtype=RECORD, count=rows)
                if len(rec) != rows:
                    raise QGInputError(path, f"truncated: file ended at splat {lo + len(rec)} of {n}")
                yield lo, rec
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror or exc}") from None


def iter_splat_blocks(path: str | os.PathLike, block_size: int = BLOCK_ROWS) -> Iterator[tuple[int, GaussianScene]]:
    """Stream a .splat file as (start index, block) in file order."""
    if block_size < 1:
        raise ValueError(f"block_size must be >= 1, got {block_size}")
    for lo, rec in _iter_records(path, int(block_size)):
        yield lo, decode_records(rec)


def read_splat(path: str | os.PathLike) -> GaussianScene:
    """Load a whole .splat file (memory: the scene plus one 32 MiB block)."""
    scene = _empty(_splat_count(path))
    for lo, rec in _iter_records(path, BLOCK_ROWS):
        decode_into(rec, scene, lo)
    return scene


def write_splat(path: str | os.PathLike, scene: GaussianScene) -> None:
    """Write a scene as .splat, atomically, block by block (higher SH bands, normals and extras dropped)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        for lo in range(0, len(scene), BLOCK_ROWS):
            encode_records(scene, lo, min(len(scene), lo + BLOCK_ROWS)).tofile(f)
