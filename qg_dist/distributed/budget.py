"""Resource declarations of the tile actors, compositor and reducer tasks (what Ray schedules against).

An actor's memory is bounded by its tile budget, not by the scene: it holds at most ``ray.cache_tiles``
loaded tiles (``BYTES_PER_GAUSSIAN`` each Gaussian, ghosts included, plus what a loaded tile's first render
memoises, ``qg_dist.sortlast.drawn.memo_bytes_per_row``) plus the working set of one render
(``RENDER_BYTES_PER_GAUSSIAN``, the CPU rasterizer's per-Gaussian projection arrays, plus one frame of
partial per view of the batch it is rendering). The same budget serves 10^6 and 10^8 Gaussians. The
numbers to declare come from the ``[ray]`` config section (qg_dist/config.py).
"""

from __future__ import annotations

from qg_dist.config import RayConfig
from qg_dist.sortlast.drawn import memo_bytes_per_row

BYTES_PER_GAUSSIAN = 250  # a loaded degree-3 tile row (qg_dist.store.reader Notes)
RENDER_BYTES_PER_GAUSSIAN = 500  # one render's projection / sort arrays + the load's transient copy
PARTIAL_BYTES_PER_PIXEL = 40  # float32 colour, T, depth, max weight + int64 id
FEATURE_BYTES_PER_PIXEL = 4  # per channel carried by the render pass
BASE_BYTES = 450 << 20  # the Python worker with numpy, numba, zarr, ray imported (measured ~420 MiB)


def actor_memory(cfg: RayConfig, max_tile_gaussians: int, max_ghosts: int, pixels_per_batch: int,
                 channels: int = 0) -> int:
    """Bytes one tile actor may use: its cache (tiles and their render memo), one render, the partials of
    one batch of views (with ``channels`` channels each)."""
    rows = int(max_tile_gaussians) + int(max_ghosts)
    per_row = BYTES_PER_GAUSSIAN + memo_bytes_per_row(BYTES_PER_GAUSSIAN, True)
    return int(BASE_BYTES + cfg.cache_tiles * rows * per_row + rows * RENDER_BYTES_PER_GAUSSIAN
               + pixels_per_batch * (PARTIAL_BYTES_PER_PIXEL + channels * FEATURE_BYTES_PER_PIXEL))


def compositor_memory(pixels_per_view: int, channels: int = 0) -> int:
    """Bytes of one compositor task: a float64 frame accumulator and one partial at a time."""
    per_px = 2 * 48 + PARTIAL_BYTES_PER_PIXEL + channels * (8 + FEATURE_BYTES_PER_PIXEL) * 2
    return int(BASE_BYTES + pixels_per_view * per_px)


def reducer_memory(cfg: RayConfig) -> int:
    """Bytes of one reducer task: its centres cache and the clustering arrays beside it."""
    return int(BASE_BYTES + 2 * cfg.reducer_cache_mb * (1 << 20))
