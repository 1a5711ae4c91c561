"""Where one view's time goes through a tile store, stage by stage, beside the monolithic render.

    python bench/store_stages.py STORE CAMERAS.json SCENE.ply [VIEW_INDEX]

For each tile the view reaches (kd front-to-back order): load (read + decode), make (own and ghost rows
merged, footprint inputs), prepare (the rasterizer's activations), footprint, raster (``render_tile``) and
composite (``FrontToBack.add``); then the monolithic render of the scene already in memory (prepare +
raster). A tiny warm-up render compiles the kernels first. Prints one line per path.
"""

from __future__ import annotations

import sys
import time

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.render.api import render, render_partial
from qg_dist.render.cpu import PreparedScene
from qg_dist.scene.io import load_scene
from qg_dist.sortlast import drawn as drawn_mod
from qg_dist.sortlast.composite import FrontToBack
from qg_dist.sortlast.render import render_store, render_tile, tiles_reaching
from qg_dist.store.order import camera_order
from qg_dist.store.reader import open_store


def store_stages(st, cam) -> tuple[int, float, dict]:
    order = camera_order(st.tree, cam)
    reach = tiles_reaching(st.index, st.clip_boxes, cam)
    acc = FrontToBack(cam.height, cam.width)
    secs = dict(load=0.0, make=0.0, prepare=0.0, footprint=0.0, raster=0.0, composite=0.0)
    n = loaded = 0
    start = time.perf_counter()
    for t in order:
        if not reach[t]:
            continue
        t0 = time.perf_counter()
        tile = st.load_tile(int(t))
        loaded += 1
        t1 = time.perf_counter()
        d = tile.drawn = drawn_mod._make(tile)
        t2 = time.perf_counter()
        d.prepared
        t3 = time.perf_counter()
        fp = d.footprint(cam)
        t4 = time.perf_counter()
        secs["load"] += t1 - t0
        secs["make"] += t2 - t1
        secs["prepare"] += t3 - t2
        secs["footprint"] += t4 - t3
        if fp is None:
            continue
        tp = render_tile(tile, cam)
        t5 = time.perf_counter()
        acc.add(tp)
        secs["raster"] += t5 - t4
        secs["composite"] += time.perf_counter() - t5
        n += 1
    secs["tiles_loaded"] = loaded
    return n, time.perf_counter() - start, secs


def main() -> None:
    store_url, cams_path, scene_path = sys.argv[1:4]
    k = int(sys.argv[4]) if len(sys.argv) > 4 else -1
    cam = read_cameras_json(cams_path)[k]
    st = open_store(store_url)
    render_store(st, cam.scaled(0.03))
    n, total, secs = store_stages(st, cam)
    print(f"store {cam.name} {cam.width}x{cam.height}: {n} tiles drawn, {total:.2f} s:",
          ", ".join(f"{k} {v:.2f}" if isinstance(v, float) else f"{k} {v}" for k, v in secs.items()))
    sc = load_scene(scene_path)
    render(sc, cam.scaled(0.03))
    t0 = time.perf_counter()
    p = PreparedScene(sc)
    t1 = time.perf_counter()
    render_partial(p, cam)
    t2 = time.perf_counter()
    print(f"monolithic: prepare {t1 - t0:.2f}, raster {t2 - t1:.2f}, {t2 - t0:.2f} s")


if __name__ == "__main__":
    main()
