"""A tile: the Gaussians of one kd leaf with their source ids, and the per-tile index entry.

``split_scene`` tiles a scene that is already in memory (tests, small scenes); the streaming importer
(:mod:`qg_dist.store.writer`) produces the same tiles on disk.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qg_dist.render.project import quat_to_rotmat
from qg_dist.scene.model import GaussianScene
from qg_dist.store.kdtree import KdTree, build_kdtree


GHOST_SIGMAS = 5.0  # a Gaussian is copied (as a ghost) into every cell within this many largest sigmas


@dataclass
class Tile:
    id: int
    scene: GaussianScene  # the tile's own Gaussians, rows in increasing source_index
    source_index: np.ndarray  # [n] int64: row of each Gaussian in the input scene
    labels: np.ndarray | None = None  # [n] int32
    # exact sort-last (qg_dist.sortlast.render): copies of the neighbours' Gaussians that can reach this
    # cell, which of the tile's own are copied elsewhere, and the cell (+-inf where it is not walled)
    ghosts: GaussianScene | None = None  # [g] rows in increasing ghost_index
    ghost_index: np.ndarray | None = None  # [g] int64 source rows of the ghosts
    ghost_labels: np.ndarray | None = None  # [g] int32 their labels (stores that keep them, else None)
    shared: np.ndarray | None = None  # [n] bool: own Gaussian also drawn (clipped) by other tiles
    clip_lo: np.ndarray | None = None  # [3] float64
    clip_hi: np.ndarray | None = None  # [3] float64
    # what rendering prepares once per loaded tile and every view reuses (qg_dist.sortlast.drawn.DrawnTile)
    drawn: object = field(default=None, repr=False, compare=False)
    # a subset of the tile's rows (qg_dist.sortlast.cull): what is memoised per tile id does not apply
    part: bool = False

    def __len__(self) -> int:
        return len(self.scene)

    @property
    def has_ghost_info(self) -> bool:
        return self.ghosts is not None and self.shared is not None and self.clip_lo is not None


@dataclass
class TileIndex:
    """Per-tile entries of the root index (T tiles)."""

    count: np.ndarray  # [T] int64
    node: np.ndarray  # [T] int32 kd node of the tile
    cell_lo: np.ndarray  # [T, 3] float64 kd cell
    cell_hi: np.ndarray  # [T, 3]
    centre_lo: np.ndarray  # [T, 3] float64 tight bounds of the centres
    centre_hi: np.ndarray  # [T, 3]
    bounds_lo: np.ndarray  # [T, 3] float64 tight bounds of the 3-sigma ellipsoids
    bounds_hi: np.ndarray  # [T, 3]
    max_scale: np.ndarray  # [T] float64 largest linear scale
    ghost_count: np.ndarray  # [T] int64 ghost copies the tile draws
    draw_lo: np.ndarray  # [T, 3] float64 bounds of the centres the tile draws (own + ghosts)
    draw_hi: np.ndarray  # [T, 3]
    draw_max_scale: np.ndarray  # [T] float64 largest linear scale the tile draws

    def __len__(self) -> int:
        return int(self.count.shape[0])

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {f"tile_{k}": getattr(self, k) for k in
                ("count", "node", "cell_lo", "cell_hi", "centre_lo", "centre_hi", "bounds_lo", "bounds_hi", "max_scale",
                 "ghost_count", "draw_lo", "draw_hi", "draw_max_scale")}

    @staticmethod
    def from_arrays(a: dict[str, np.ndarray]) -> "TileIndex":
        f64 = np.float64
        return TileIndex(
            np.asarray(a["tile_count"], np.int64), np.asarray(a["tile_node"], np.int32),
            np.asarray(a["tile_cell_lo"], f64), np.asarray(a["tile_cell_hi"], f64),
            np.asarray(a["tile_centre_lo"], f64), np.asarray(a["tile_centre_hi"], f64),
            np.asarray(a["tile_bounds_lo"], f64), np.asarray(a["tile_bounds_hi"], f64),
            np.asarray(a["tile_max_scale"], f64), np.asarray(a["tile_ghost_count"], np.int64),
            np.asarray(a["tile_draw_lo"], f64), np.asarray(a["tile_draw_hi"], f64),
            np.asarray(a["tile_draw_max_scale"], f64),
        )


def sigma3_half_extents(log_scales: np.ndarray, quats: np.ndarray) -> np.ndarray:
    """[n, 3] float64 half widths of the axis-aligned box of each 3-sigma ellipsoid (exact, not the sphere
    bound): 3 * sqrt(Sigma_kk), Sigma = R diag(s^2) R^T."""
    if len(log_scales) == 0:
        return np.zeros((0, 3))
    rot = quat_to_rotmat(quats)  # [n, 3, 3]
    s2 = np.exp(2.0 * np.asarray(log_scales, np.float64))  # [n, 3]
    return 3.0 * np.sqrt(np.einsum("nkj,nj->nk", rot * rot, s2))


class StatsAccumulator:
    """Running per-tile centre bounds, 3-sigma bounds and max scale over blocks of Gaussians."""

    def __init__(self, n_tiles: int):
        inf = np.inf
        self.centre_lo = np.full((n_tiles, 3), inf)
        self.centre_hi = np.full((n_tiles, 3), -inf)
        self.bounds_lo = np.full((n_tiles, 3), inf)
        self.bounds_hi = np.full((n_tiles, 3), -inf)
        self.max_scale = np.full(n_tiles, -inf)
        self.ghost_count = np.zeros(n_tiles, np.int64)
        self.draw_lo = np.full((n_tiles, 3), inf)  # centres of own Gaussians and ghosts
        self.draw_hi = np.full((n_tiles, 3), -inf)
        self.draw_max_scale = np.full(n_tiles, -inf)

    def add_sorted(self, tiles: np.ndarray, starts: np.ndarray, block: GaussianScene) -> None:
        """``block`` rows grouped by tile: tile ``tiles[k]`` owns rows ``starts[k] : starts[k + 1]``."""
        pos = block.positions.astype(np.float64)
        half = sigma3_half_extents(block.scales, block.quats)
        smax = np.exp(block.scales.max(axis=1).astype(np.float64))
        red = lambda f, x: f.reduceat(x, starts, axis=0)  # noqa: E731
        np.minimum.at(self.centre_lo, tiles, red(np.minimum, pos))
        np.maximum.at(self.centre_hi, tiles, red(np.maximum, pos))
        np.minimum.at(self.bounds_lo, tiles, red(np.minimum, pos - half))
        np.maximum.at(self.bounds_hi, tiles, red(np.maximum, pos + half))
        np.maximum.at(self.max_scale, tiles, red(np.maximum, smax))
        np.minimum.at(self.draw_lo, tiles, red(np.minimum, pos))
        np.maximum.at(self.draw_hi, tiles, red(np.maximum, pos))
        np.maximum.at(self.draw_max_scale, tiles, red(np.maximum, smax))

    def add_ghosts(self, tiles: np.ndarray, positions: np.ndarray, log_scales: np.ndarray) -> None:
        """Ghost copies: Gaussian k (``positions[k]``, ``log_scales[k]``) is drawn by tile ``tiles[k]`` too."""
        if len(tiles) == 0:
            return
        pos = np.asarray(positions, np.float64)
        np.add.at(self.ghost_count, tiles, 1)
        np.minimum.at(self.draw_lo, tiles, pos)
        np.maximum.at(self.draw_hi, tiles, pos)
        np.maximum.at(self.draw_max_scale, tiles, np.exp(np.asarray(log_scales, np.float64).max(axis=1)))

    def index(self, tree: KdTree) -> TileIndex:
        nodes = tree.tile_nodes
        return TileIndex(tree.count[nodes], nodes, tree.cell_lo[nodes], tree.cell_hi[nodes],
                         self.centre_lo, self.centre_hi, self.bounds_lo, self.bounds_hi, self.max_scale,
                         self.ghost_count, self.draw_lo, self.draw_hi, self.draw_max_scale)


def group_by_tile(owner: np.ndarray, n_tiles: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(order, tiles, starts): ``order`` sorts rows by tile (stable: source order kept inside a tile);
    tile ``tiles[k]`` holds sorted rows ``starts[k] : starts[k + 1]`` (``starts`` has one extra end entry)."""
    order = np.argsort(owner, kind="stable")
    counts = np.bincount(owner, minlength=n_tiles)
    tiles = np.flatnonzero(counts)
    ends = np.cumsum(counts[tiles])
    starts = np.concatenate([[0], ends]).astype(np.int64)
    return order, tiles.astype(np.int32), starts


def ghost_radius(log_scales: np.ndarray) -> np.ndarray:
    """[n] float64 radius around each centre within which the Gaussian can be drawn: ``GHOST_SIGMAS``
    largest sigmas (the EWA splat's alpha >= 1/255 support, projected back to the Gaussian's depth, lies
    within 4.4 sigma_max plus ~2 pixels' worth at that depth; see qg_dist.sortlast.render)."""
    return GHOST_SIGMAS * np.exp(np.asarray(log_scales, np.float64).max(axis=1))


def ghost_pairs(tree: KdTree, positions: np.ndarray, log_scales: np.ndarray, index: np.ndarray,
                owner: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rows, tiles): Gaussian ``rows[k]`` must be copied into tile ``tiles[k]`` (never its own tile)."""
    rad = ghost_radius(log_scales)[:, None]
    p = np.asarray(positions, np.float64)
    rows, tiles = tree.route_boxes(p - rad, p + rad, index)
    other = tiles != owner[rows]
    return rows[other], tiles[other]


def clip_box(tree: KdTree, tile_id: int) -> tuple[np.ndarray, np.ndarray]:
    """The tile's cell with -inf / +inf on faces that are not walls: the cells of all tiles partition space."""
    lo_wall, hi_wall = wall_faces(tree)
    node = tree.tile_nodes[tile_id]
    lo = np.where(lo_wall[node], tree.cell_lo[node], -np.inf)
    hi = np.where(hi_wall[node], tree.cell_hi[node], np.inf)
    return lo, hi


def clip_boxes(tree: KdTree) -> tuple[np.ndarray, np.ndarray]:
    """``clip_box`` of every tile at once: (lo [T, 3], hi [T, 3])."""
    lo_wall, hi_wall = wall_faces(tree)
    nodes = np.asarray(tree.tile_nodes)
    lo = np.where(lo_wall[nodes], tree.cell_lo[nodes], -np.inf)
    hi = np.where(hi_wall[nodes], tree.cell_hi[nodes], np.inf)
    return lo, hi


def split_scene(scene: GaussianScene, max_per_tile: int, *, labels: np.ndarray | None = None,
                ghosts: bool = True) -> tuple[KdTree, TileIndex, list[Tile]]:
    """Tile an in-memory scene: the kd-tree, the index and every tile (same tiles as the importer);
    ``ghosts``: with the ghost copies and clip boxes for exact sort-last rendering."""
    n = len(scene)
    tree = build_kdtree(scene.positions, max_per_tile, extents=sigma3_half_extents(scene.scales, scene.quats))
    src = np.arange(n, dtype=np.int64)
    owner = tree.route(scene.positions, src)
    order, tiles, starts = group_by_tile(owner, tree.n_tiles)
    stats = StatsAccumulator(tree.n_tiles)
    stats.add_sorted(tiles, starts[:-1], scene.subset(order))
    if ghosts:
        g_rows, g_tiles = ghost_pairs(tree, scene.positions, scene.scales, src, owner)
        shared = np.zeros(n, bool)
        shared[g_rows] = True
        stats.add_ghosts(g_tiles, scene.positions[g_rows], scene.scales[g_rows])
        g_order = np.lexsort((g_rows, g_tiles))
        g_rows, g_tiles = g_rows[g_order], g_tiles[g_order]
        g_start = np.searchsorted(g_tiles, np.arange(tree.n_tiles + 1))
    out = []
    for k, t in enumerate(tiles):
        rows = order[starts[k]: starts[k + 1]]
        tile = Tile(int(t), scene.subset(rows), src[rows],
                    None if labels is None else np.asarray(labels, np.int32)[rows])
        if ghosts:
            gr = g_rows[g_start[t]: g_start[t + 1]]
            tile.ghosts, tile.ghost_index, tile.shared = scene.subset(gr), src[gr], shared[rows]
            tile.clip_lo, tile.clip_hi = clip_box(tree, int(t))
        out.append(tile)
    return tree, stats.index(tree), out


def wall_faces(tree: KdTree) -> tuple[np.ndarray, np.ndarray]:
    """(lo_wall, hi_wall) [M, 3] bool: which faces of each node's cell are split planes (walls shared with
    another cell) rather than the open outside of the root box."""
    lo = np.zeros((tree.n_nodes, 3), bool)
    hi = np.zeros((tree.n_nodes, 3), bool)
    for i in range(tree.n_nodes):  # preorder: parents first
        a = int(tree.axis[i])
        if a < 0:
            continue
        for c in (tree.left[i], tree.right[i]):
            lo[c], hi[c] = lo[i], hi[i]
        if a < 3:
            hi[tree.left[i], a] = True
            lo[tree.right[i], a] = True
    return lo, hi


def straddles_wall(tree: KdTree, scene: GaussianScene, owner: np.ndarray) -> np.ndarray:
    """[n] bool: the 3-sigma box of Gaussian i pokes through a wall of its tile's cell (``owner`` [n] its tile).
    These are the Gaussians a sort-last composite can blend in a different order than a single-pass render."""
    node = tree.tile_nodes[np.asarray(owner)]
    lo_wall, hi_wall = wall_faces(tree)
    half = sigma3_half_extents(scene.scales, scene.quats)
    p = scene.positions.astype(np.float64)
    out_lo = (p - half < tree.cell_lo[node]) & lo_wall[node]
    out_hi = (p + half > tree.cell_hi[node]) & hi_wall[node]
    return np.any(out_lo | out_hi, axis=1)
