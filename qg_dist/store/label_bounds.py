"""The instances' bounds of a labelled tile store (qg_dist.scene.label_bounds), in one pass over the tiles'
``labels``, ``positions`` and ``scales`` arrays (own rows only: a ghost is a copy of a row some tile owns).

Memory: one tile's three columns at a time plus 7 floats per instance. Time: ~1 s per 10^7 Gaussians here
(blosc-lz4 decode of 28 bytes per Gaussian); a source keeps the result for the process.
"""

from __future__ import annotations

from tqdm import tqdm

from qg_dist.errors import QGInputError
from qg_dist.scene.label_bounds import LabelBounds


def store_label_bounds(store, *, progress: bool = False) -> LabelBounds:
    if not store.has_labels:
        raise QGInputError(store.url, "the store has no labels (import it with qg tile --labels L.npy)")
    parts = []
    # the bar shows only when the pass is long (~10 s at 10^8): a small store's pass stays silent
    for t in tqdm(range(store.n_tiles), desc="instance bounds", unit="tile", disable=not progress, delay=2):
        lab = store.tile_column(t, "labels")
        if not (lab >= 0).any():
            continue
        parts.append(LabelBounds.of_rows(lab, store.tile_column(t, "positions"), store.tile_column(t, "scales")))
    return LabelBounds.merge(parts)
