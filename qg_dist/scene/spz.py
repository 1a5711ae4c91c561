"""Niantic SPZ: gzip container (v1-v3) or raw NGSP header + per-section zstd streams (v4).

Decoding is gsply's (``gsply.read_spz``, which follows Niantic's load-spz.cc: 24-bit fixed-point
positions, 8-bit alpha / colour / log-scale, smallest-three or xyz rotations, 8-bit SH). gsply returns
SPZ's own axes, RUB (x right, y up, z back); Inria PLY scenes (and everything in qg-dist) are RDF
(x right, y down, z forward). The change of frame F = diag(1, -1, -1) is a 180 degree turn about x:

- positions (x, y, z) -> (x, -y, -z)
- quaternions (w, x, y, z) -> (w, x, -y, -z)   (F R F for the rotation R)
- SH coefficients: each basis function is a polynomial in (x, y, z); it flips sign with the number of
  odd powers of y and z, see ``SH_RUB_TO_RDF``.

The same map converts back (F is its own inverse). Opacity bytes 0 / 255 decode as in ``splat``.
Before calling gsply we check the header ourselves so a bad file gets a one-line QGInputError.
"""

from __future__ import annotations

import os
import struct
import zlib

import numpy as np

from qg_dist.errors import QGInputError
from qg_dist.scene.model import GaussianScene
from qg_dist.scene.splat import ALPHA_EPS, alpha_to_logit
from qg_dist.util.atomic import atomic_path

NGSP_MAGIC = 0x5053474E  # b"NGSP" little endian
GZIP_MAGIC = b"\x1f\x8b"

# sign of sh[:, 1 + k] under (x, y, z) -> (x, -y, -z), Inria basis order (k = 0 .. 14)
#   degree 1: y, z, x                      -> -, -, +
#   degree 2: xy, yz, 3z^2-1, xz, x^2-y^2  -> -, +, +, -, +
#   degree 3: y(3x^2-y^2), xyz, y(5z^2-1), z(5z^2-3), x(5z^2-1), z(x^2-y^2), x(x^2-3y^2)
#                                          -> -, +, -, -, +, -, +
SH_RUB_TO_RDF = np.array([-1, -1, 1, -1, 1, 1, -1, 1, -1, 1, -1, -1, 1, -1, 1], np.float32)
POS_FLIP = np.array([1, -1, -1], np.float32)
QUAT_FLIP = np.array([1, 1, -1, -1], np.float32)


def flip_frame(scene: GaussianScene) -> GaussianScene:
    """RUB <-> RDF (self-inverse). Returns a new scene; the input is untouched."""
    k = scene.sh.shape[1] - 1
    sh = scene.sh.copy()
    sh[:, 1:, :] *= SH_RUB_TO_RDF[:k, None]
    return GaussianScene(positions=scene.positions * POS_FLIP, scales=scene.scales.copy(),
                         quats=scene.quats * QUAT_FLIP, opacity=scene.opacity.copy(), sh=sh,
                         normals=None if scene.normals is None else scene.normals * POS_FLIP,
                         extra=dict(scene.extra))


def _check_header(path, raw: bytes) -> None:
    if len(raw) >= 2 and raw[:2] == GZIP_MAGIC:
        try:
            head = zlib.decompressobj(31).decompress(raw[:1 << 16], 16)
        except zlib.error as exc:
            raise QGInputError(path, f"corrupt gzip SPZ: {exc}") from None
        if len(head) < 16:
            raise QGInputError(path, "truncated: SPZ header is shorter than 16 bytes")
        magic, version, n, degree, frac, flags, _ = struct.unpack("<IIIBBBB", head)
        if magic != NGSP_MAGIC:
            raise QGInputError(path, "gzip file is not an SPZ scene (no NGSP magic)")
        if version not in (1, 2, 3):
            raise QGInputError(path, f"unsupported gzip SPZ version {version} (expected 1-3)")
    elif len(raw) >= 4 and struct.unpack_from("<I", raw)[0] == NGSP_MAGIC:
        if len(raw) < 32:
            raise QGInputError(path, f"truncated: NGSP header needs 32 bytes, file has {len(raw)}")
        magic, version, n, degree, frac, flags, streams, toc = struct.unpack_from("<IIIBBBBI", raw)
        if version != 4:
            raise QGInputError(path, f"unsupported NGSP SPZ version {version} (expected 4)")
        end = toc + 16 * streams
        if toc < 32 or end > len(raw):
            raise QGInputError(path, "truncated: SPZ table of contents lies past the end of the file")
        need = end + sum(struct.unpack_from("<Q", raw, toc + 16 * i)[0] for i in range(streams))
        if need > len(raw):
            raise QGInputError(path, f"truncated: SPZ streams need {need} bytes, file has {len(raw)} "
                                     f"({n} splats declared)")
    else:
        raise QGInputError(path, "not an SPZ file (neither gzip nor NGSP magic)")
    if degree > 3:
        raise QGInputError(path, f"SPZ SH degree {degree} is not 0-3")
    if not 1 <= frac <= 24:
        raise QGInputError(path, f"SPZ fractional bits {frac} is not 1-24")


def read_spz(path: str | os.PathLike) -> GaussianScene:
    """Load an SPZ file into the PLY (RDF) frame. Memory: the file, its inflated sections and the scene."""
    try:
        raw = open(path, "rb").read()
    except FileNotFoundError:
        raise QGInputError(path, "file not found") from None
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror or exc}") from None
    if not raw:
        raise QGInputError(path, "empty file")
    _check_header(path, raw)
    del raw
    import gsply  # numba-compiled decoder; imported here so PLY-only users never pay for it

    try:
        g = gsply.read_spz(path)
    except Exception as exc:  # noqa: BLE001 - any decoder failure on a bad file is the file's fault
        msg = str(exc).replace(f": {path}", "").replace(os.fspath(path), "").strip()
        raise QGInputError(path, f"truncated or corrupt SPZ: {msg}") from None
    n = g.means.shape[0]
    shn = g.shN if g.shN is not None and np.asarray(g.shN).size else np.zeros((n, 0, 3), np.float32)
    sh = np.concatenate([np.asarray(g.sh0, np.float32)[:, None, :], np.asarray(shn, np.float32)], axis=1)
    alpha = 1.0 / (1.0 + np.exp(-np.asarray(g.opacities, np.float64)))
    rub = GaussianScene(positions=np.ascontiguousarray(g.means, np.float32),
                        scales=np.ascontiguousarray(g.scales, np.float32),
                        quats=np.ascontiguousarray(g.quats, np.float32),
                        opacity=alpha_to_logit(np.round(alpha * 255.0) / 255.0), sh=sh)
    return flip_frame(rub)


def write_spz(path: str | os.PathLike, scene: GaussianScene, *, version: int = 3) -> None:
    """Write a scene as SPZ (``version`` 3: gzip, 4: NGSP/zstd), atomically, converting RDF -> RUB.

    Lossy: positions to 1/4096 (12 fractional bits, |x| < 2048), log-scales to 1/16, alpha / colour to
    8 bits, rotations to 9 bits per component, SH to 1/128. Normals and extras are dropped."""
    import gsply

    rub = flip_frame(scene)
    k = scene.sh.shape[1] - 1
    data = gsply.GSData.from_arrays(
        means=rub.positions, scales=rub.scales, quats=rub.quats, opacities=rub.opacity,
        sh0=np.ascontiguousarray(rub.sh[:, 0, :]), shN=np.ascontiguousarray(rub.sh[:, 1:, :]) if k else None,
        format="ply")
    with atomic_path(path, suffix=".spz") as tmp:
        gsply.write_spz(tmp, data, version=version)


__all__ = ["read_spz", "write_spz", "flip_frame", "SH_RUB_TO_RDF", "ALPHA_EPS"]
