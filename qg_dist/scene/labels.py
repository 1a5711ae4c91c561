"""Ground truth of labelled scenes: ``labels.npy`` (int32 per Gaussian, -1 background) and ``instances.json``."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np

from qg_dist.errors import QGInputError


@dataclass
class Instance:
    id: int
    category: str
    text: str
    attributes: dict = field(default_factory=dict)
    count: int = 0


def read_labels(path: str | os.PathLike, n_gaussians: int | None = None, *, mmap: bool = False) -> np.ndarray:
    """labels.npy as int32 [N]; with ``mmap`` the memory-mapped array as stored (any integer dtype)."""
    path = os.fspath(path)
    try:
        labels = np.load(path, mmap_mode="r", allow_pickle=False)
    except FileNotFoundError:
        raise QGInputError(path, "no such file") from None
    except (ValueError, OSError) as exc:
        raise QGInputError(path, f"not a .npy array: {exc}") from None
    if labels.ndim != 1 or labels.dtype.kind not in "iu":
        raise QGInputError(path, f"labels must be a 1-D integer array, got {labels.dtype} {labels.shape}")
    if n_gaussians is not None and len(labels) != n_gaussians:
        raise QGInputError(path, f"{len(labels)} labels for a scene of {n_gaussians} Gaussians")
    return labels if mmap else np.asarray(labels, np.int32)


def read_instances(path: str | os.PathLike) -> tuple[str, list[Instance]]:
    """(scene name, instances) from instances.json."""
    path = os.fspath(path)
    try:
        data = json.loads(open(path, encoding="utf-8").read())
    except FileNotFoundError:
        raise QGInputError(path, "no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise QGInputError(path, f"not valid JSON: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("instances"), list):
        raise QGInputError(path, 'expected {"scene": str, "instances": [...]}')
    out = []
    for k, e in enumerate(data["instances"]):
        if not isinstance(e, dict) or not all(f in e for f in ("id", "category", "text")):
            raise QGInputError(path, f"instance {k} needs id, category and text")
        out.append(Instance(int(e["id"]), str(e["category"]), str(e["text"]), dict(e.get("attributes", {})),
                            int(e.get("count", 0))))
    if len({i.id for i in out}) != len(out):
        raise QGInputError(path, "instance ids are not unique")
    return str(data.get("scene", "")), out
