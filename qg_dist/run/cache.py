"""Persisted query views and per-(query, view) candidates: a killed job resumes, a later query starts warm.

    cache = RunCache("OUT/.qg-cache", source.identity(), backend="cpu")
    cache.put_view(rendered)                 # views/<key>.npz: rgb, max_id, max_weight of one camera (and
                                             # for a store, where each tile drew)
    cache.put_totals(camera, totals)         # views/<key>.totals.npz: Gaussians the view sees, pixels each wins
    cache.put_candidates(seg_key, text, camera, c)  # candidates/<key>.npz: one query's mask and votes in it
    cache.view(index, camera) / cache.candidates(seg_key, text, index, camera, totals) -> the object, or None

Keys are SHA-256 digests of everything that decides the content: the scene's identity (file path, size
and mtime; for a store its URL, root description and index), the camera (intrinsics, pose, name), the
render backend; candidates add the segmenter's identity and the query text (as the segmenter normalises
it). A different scene, camera, backend, segmenter setting or query never reads a stale entry. Every file
is written to a temporary name and renamed, so a driver killed mid-write leaves no partial entry: a re-run
of the same job loads what is there and computes only the rest (the outputs are keyed by (job, query,
view), so nothing is counted twice).

Notes: a view costs ~8 bytes per pixel (rgb uint8, max_id int32, max_weight float32) plus 16 bytes per
Gaussian it sees; one query's candidates 16 bytes per Gaussian its mask hits plus one bit per pixel. The
cache is plain files: delete the folder to drop it.
"""

from __future__ import annotations

import dataclasses
import io
import os
from pathlib import Path

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.candidates import ViewCandidates, ViewTotals
from qg_dist.query.views import RenderedView
from qg_dist.sortlast.drawn_blocks import DrawnBlocks
from qg_dist.sources.identity import digest, file_identity
from qg_dist.util.atomic import atomic_write_bytes
from qg_dist.util.images import to_uint8

VIEW_FORMAT = 3  # bump when the stored layout of a view (or the meaning of its key) changes
FORMAT = 4  # the same for candidates and the other entries


def camera_identity(cam: Camera) -> list:
    return [cam.name, cam.width, cam.height, float(cam.fx), float(cam.fy), cam.ppx, cam.ppy,
            np.asarray(cam.R, np.float64).round(12).tolist(), np.asarray(cam.t, np.float64).round(12).tolist()]


def _or_empty(a: np.ndarray | None) -> np.ndarray:
    return np.zeros(0, np.int64) if a is None else a


DEPTH_RULE = 2  # how ViewTotals.depth is made (candidates.winner_depth): a depth kept by another rule is made again


def _npz_bytes(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _load_npz(path: Path) -> dict | None:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        return None
    except Exception:  # a damaged entry (disk full, foreign file): recompute it
        return None


class RunCache:
    def __init__(self, root: str | os.PathLike, scene_id: str, *, backend: str):
        self.root = Path(root)
        self.scene_id = scene_id
        self.backend = backend
        self.views_loaded = self.views_stored = self.candidates_loaded = self.candidates_stored = 0
        self.embeddings = BlobStore(self.root / "embeddings")  # per view image, for segmenters that encode it

    def view_key(self, cam: Camera) -> str:
        return digest(VIEW_FORMAT, "view", self.scene_id, self.backend, camera_identity(cam))

    def _view_path(self, cam: Camera) -> Path:
        return self.root / "views" / f"{self.view_key(cam)}.npz"

    def _cand_path(self, seg_key: str, text: str, cam: Camera) -> Path:
        return self.root / "candidates" / f"{digest(FORMAT, 'cand', self.view_key(cam), seg_key, text)}.npz"

    # -- views -------------------------------------------------------------------------------------------

    def view(self, index: int, cam: Camera) -> RenderedView | None:
        z = _load_npz(self._view_path(cam))
        if z is None or z["max_id"].shape != (cam.height, cam.width):
            return None
        self.views_loaded += 1
        rgb = z["rgb"]
        rgb = rgb.astype(np.float32) / np.float32(255.0) if rgb.dtype == np.uint8 else rgb.astype(np.float32)
        return RenderedView(index, cam, rgb, z["max_id"].astype(np.int64), z["max_weight"].astype(np.float32),
                            drawn=DrawnBlocks.from_arrays(z))

    def put_view(self, v: RenderedView) -> None:
        """The image as 8-bit (what a segmenter or a preview takes anyway), the max-weight ids as int32 when
        they fit: 2.75 MB for a 512x512 view instead of 4.5, written in half the time."""
        ids = v.max_id
        small = ids.size == 0 or int(ids.max()) < np.iinfo(np.int32).max
        extra = {} if v.drawn is None else v.drawn.to_arrays()
        atomic_write_bytes(self._view_path(v.camera), _npz_bytes(
            rgb=to_uint8(v.rgb), max_id=ids.astype(np.int32 if small else np.int64),
            max_weight=v.max_weight.astype(np.float32), **extra))
        self.views_stored += 1

    # -- per-view totals and per-(query, view) candidates ----------------------------------------------

    def _totals_path(self, cam: Camera) -> Path:
        return self.root / "views" / f"{self.view_key(cam)}.totals.npz"

    def totals(self, cam: Camera) -> ViewTotals | None:
        z = _load_npz(self._totals_path(cam))
        if z is None:
            return None
        same_rule = "depth" in z and int(z.get("depth_rule", -1)) == DEPTH_RULE
        return ViewTotals(z["ids"], z["total"], z["depth"] if same_rule else None)

    def put_totals(self, cam: Camera, t: ViewTotals) -> None:
        extra = {} if t.depth is None else {"depth": t.depth, "depth_rule": np.int64(DEPTH_RULE)}
        atomic_write_bytes(self._totals_path(cam), _npz_bytes(ids=t.ids, total=t.total, **extra))

    def candidates(self, seg_key: str, text: str, index: int, cam: Camera, totals: ViewTotals) -> ViewCandidates | None:
        z = _load_npz(self._cand_path(seg_key, text, cam))
        if z is None:
            return None
        self.candidates_loaded += 1
        return ViewCandidates(index, z["in_ids"], z["in_count"], z["mask"], tuple(int(s) for s in z["shape"]), totals,
                              z["near_ids"], z["near_count"], float(z["against"]), cam, int(z["band"]))

    def has_candidates(self, seg_key: str, text: str, cam: Camera) -> bool:
        return self._cand_path(seg_key, text, cam).is_file()

    def put_candidates(self, seg_key: str, text: str, cam: Camera, c: ViewCandidates) -> None:
        atomic_write_bytes(self._cand_path(seg_key, text, cam), _npz_bytes(
            in_ids=c.in_ids, in_count=c.in_count, mask=c.mask_bits, shape=np.asarray(c.shape, np.int64),
            near_ids=_or_empty(c.near_ids), near_count=_or_empty(c.near_count), against=np.float64(c.against),
            band=np.int64(c.band)))
        self.candidates_stored += 1

    def stats(self) -> dict:
        return {"cache": str(self.root), "views_loaded": self.views_loaded, "views_rendered": self.views_stored,
                "candidates_loaded": self.candidates_loaded, "candidates_computed": self.candidates_stored,
                "embeddings_loaded": self.embeddings.loaded, "embeddings_computed": self.embeddings.stored}


class BlobStore:
    """Arrays by key, one npz per key under ``root`` (written atomically): what a segmenter persists per view
    image, e.g. SAM embeddings (``SamOnnx(store=...)``: 2 MiB per view as float16)."""

    def __init__(self, root: Path):
        self.root = Path(root)
        self.loaded = self.stored = 0

    def get(self, key: str) -> dict | None:
        z = _load_npz(self.root / f"{digest(FORMAT, 'blob', key)}.npz")
        if z is not None:
            self.loaded += 1
        return z

    def put(self, key: str, arrays: dict) -> None:
        atomic_write_bytes(self.root / f"{digest(FORMAT, 'blob', key)}.npz", _npz_bytes(**arrays))
        self.stored += 1


def segmenter_identity(seg_cfg, **paths) -> str:
    """A digest of the segmenter's settings and of the files it reads (labels, instances, a masks folder
    with every file in it, a models folder): candidates made with other inputs are never reused."""
    ident = {k: file_identity(v) for k, v in sorted(paths.items()) if v is not None}
    masks = paths.get("masks_dir")
    if masks is not None and Path(masks).is_dir():
        ident["masks_files"] = sorted([str(p.relative_to(masks)), *file_identity(p)[1:]]
                                      for p in Path(masks).rglob("*") if p.is_file())
    return digest(FORMAT, "segmenter", dataclasses.asdict(seg_cfg), ident)
