"""Where each tile drew in a view: per tile, the 16x16-pixel blocks holding a pixel it covered (its
partial's transmittance below 1), recorded while a view is composited and kept with the view.

A tile whose partial has transmittance exactly 1 at a pixel drew nothing there (no Gaussian of it passed the
rasterizer's alpha cut), so its partial is the identity of ``over`` at that pixel: a later render of a window
of the view (a label window, qg_dist.sources.label_window) needs only the tiles whose blocks meet the
window, and gives the same pixels as the full render. A tile's rect alone says much less: in an aerial
view most tiles' rects cover a large part of the frame.

    rec = BlockRecorder(height, width)
    rec.add(tp)                          # each TilePartial composited (None: skipped)
    d = rec.result()                     # DrawnBlocks: tiles [k], bits [k, nbytes], grid (rows, cols)
    d.meeting((x0, y0, x1, y1))          # tile ids that drew in that rect

Memory: one bit per block per tile (a 480x270 view of 64 tiles: 4 KB).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BLOCK = 16  # pixels per block side


@dataclass(frozen=True)
class DrawnBlocks:
    tiles: np.ndarray  # [k] int32, in the order they were composited
    bits: np.ndarray  # [k, ceil(rows * cols / 8)] uint8: np.packbits of each tile's [rows, cols] blocks
    grid: tuple[int, int]  # (rows, cols) of blocks

    def blocks(self) -> np.ndarray:
        """[k, rows, cols] bool."""
        r, c = self.grid
        return np.unpackbits(self.bits, axis=1, count=r * c).reshape(len(self.tiles), r, c).astype(bool)

    def meeting(self, rect) -> np.ndarray:
        """int64 tile ids that drew in some pixel of the blocks ``rect`` (x0, y0, x1, y1) touches."""
        if rect is None or len(self.tiles) == 0:
            return np.zeros(0, np.int64)
        x0, y0, x1, y1 = rect
        sub = self.blocks()[:, y0 // BLOCK:(y1 - 1) // BLOCK + 1, x0 // BLOCK:(x1 - 1) // BLOCK + 1]
        return self.tiles[sub.reshape(len(self.tiles), -1).any(axis=1)].astype(np.int64)

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {"drawn_tiles": self.tiles, "drawn_bits": self.bits, "drawn_grid": np.asarray(self.grid, np.int64)}

    @classmethod
    def from_arrays(cls, z) -> "DrawnBlocks | None":
        if "drawn_tiles" not in z:
            return None
        g = np.asarray(z["drawn_grid"]).tolist()
        return cls(np.asarray(z["drawn_tiles"], np.int32), np.asarray(z["drawn_bits"], np.uint8),
                   (int(g[0]), int(g[1])))


class BlockRecorder:
    def __init__(self, height: int, width: int):
        self.grid = (-(-int(height) // BLOCK), -(-int(width) // BLOCK))
        self.tiles: list[int] = []
        self.rows: list[np.ndarray] = []

    def add(self, tp) -> None:
        """Record where the placed partial ``tp`` (TilePartial | None) drew."""
        if tp is None:
            return
        x0, y0, _, _ = tp.rect
        ys, xs = np.nonzero(tp.partial.transmittance < 1)
        b = np.zeros(self.grid, bool)
        b[(ys + y0) // BLOCK, (xs + x0) // BLOCK] = True
        self.tiles.append(int(tp.tile))
        self.rows.append(np.packbits(b.ravel()))

    def result(self) -> DrawnBlocks:
        n = -(-self.grid[0] * self.grid[1] // 8)
        bits = np.stack(self.rows) if self.rows else np.zeros((0, n), np.uint8)
        return DrawnBlocks(np.asarray(self.tiles, np.int32), bits, self.grid)
