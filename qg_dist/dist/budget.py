"""Resource declarations of the tile actors and compositor tasks (what Ray schedules against).

An actor's memory is bounded by its tile budget, not by the scene: it holds at most ``cache_tiles`` loaded
tiles (``BYTES_PER_GAUSSIAN`` each Gaussian, ghosts included) plus the working set of one render
(``RENDER_BYTES_PER_GAUSSIAN``, the CPU rasterizer's per-Gaussian projection arrays, plus one frame of
partial per view of the batch it is rendering). The same budget serves 10^6 and 10^8 Gaussians.
"""

from __future__ import annotations

from dataclasses import dataclass

BYTES_PER_GAUSSIAN = 250  # a loaded degree-3 tile row (qg_dist.store.reader Notes)
MEMO_BYTES_PER_GAUSSIAN = 200  # what a loaded tile's first render memoises (qg_dist.tiles.drawn)
RENDER_BYTES_PER_GAUSSIAN = 500  # one render's projection / sort arrays + the load's transient copy
PARTIAL_BYTES_PER_PIXEL = 40  # float32 colour, T, depth, max weight + int64 id
FEATURE_BYTES_PER_PIXEL = 4  # per label channel carried by the render pass
BASE_BYTES = 450 << 20  # the Python worker with numpy, numba, zarr, ray imported (measured ~420 MiB)


@dataclass(frozen=True)
class ActorBudget:
    """What one tile actor declares to Ray."""

    num_cpus: float = 1.0  # CPUs per tile actor (held for the actor's lifetime)
    num_gpus: float = 0.25  # GPUs per tile actor, declared only when the cluster has a GPU
    cache_tiles: int = 2  # loaded tiles kept per actor (LRU); 1 tile is read once per batch anyway
    compositor_cpus: float = 1.0  # CPUs per compositor task (one task folds one view)
    max_restarts: int = 3  # actor restarts after a crash (fault tolerance)
    max_task_retries: int = 3  # retries of a render call on a restarted actor (calls are pure)

    def __post_init__(self):
        if self.num_cpus <= 0 or self.compositor_cpus <= 0:
            raise ValueError("num_cpus and compositor_cpus must be > 0")
        if self.num_gpus < 0 or self.cache_tiles < 1:
            raise ValueError("num_gpus must be >= 0 and cache_tiles >= 1")

    def actor_memory(self, max_tile_gaussians: int, max_ghosts: int, pixels_per_batch: int,
                     channels: int = 0) -> int:
        """Bytes one tile actor may use: its cache (tiles and their render memo), one render, the partials
        of one batch of views (with ``channels`` label channels each)."""
        rows = int(max_tile_gaussians) + int(max_ghosts)
        return int(BASE_BYTES + self.cache_tiles * rows * (BYTES_PER_GAUSSIAN + MEMO_BYTES_PER_GAUSSIAN)
                   + rows * RENDER_BYTES_PER_GAUSSIAN
                   + pixels_per_batch * (PARTIAL_BYTES_PER_PIXEL + channels * FEATURE_BYTES_PER_PIXEL))

    def compositor_memory(self, pixels_per_view: int, channels: int = 0) -> int:
        """Bytes of one compositor task: a float64 frame accumulator and one partial at a time."""
        per_px = 2 * 48 + PARTIAL_BYTES_PER_PIXEL + channels * (8 + FEATURE_BYTES_PER_PIXEL) * 2
        return int(BASE_BYTES + pixels_per_view * per_px)
