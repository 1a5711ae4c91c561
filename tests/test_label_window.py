"""Label renders drawn only in the window their instances can reach (qg_dist.sources.label_window): the
instances' bounds, the conservative footprint, and masks equal to the full-frame render's."""

from __future__ import annotations

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.config import Config
from qg_dist.executors.local import LocalExecutor
from qg_dist.render.channels import LabelSets, coverage_masks
from qg_dist.scene.label_bounds import LabelBounds
from qg_dist.sortlast.footprint import labels_footprint
from qg_dist.sortlast.rects import rect_mask
from qg_dist.sources import open_source
from qg_dist.sources.label_window import spec_window


@pytest.fixture(scope="module")
def city(city_small, tmp_path_factory):
    from qg_dist.store.writer import import_scene

    store = tmp_path_factory.mktemp("lw") / "city.zarr"
    import_scene(city_small / "scene.ply", store, max_per_tile=6000, labels=city_small / "labels.npy")
    mem = open_source(city_small / "scene.ply").labelled(None)
    st = open_source(store).labelled(None)
    cams = read_cameras_json(city_small / "cameras.json")
    return mem, st, cams


def test_bounds_are_each_instances_box_and_largest_scale(city):
    mem, st, _ = city
    lab, sc = mem.labels, mem.scene
    b = mem.label_bounds()
    assert list(b.labels) == sorted(set(int(x) for x in lab if x >= 0))
    for k, l in enumerate(b.labels):
        rows = lab == l
        np.testing.assert_array_equal(b.lo[k], sc.positions[rows].astype(np.float64).min(axis=0))
        np.testing.assert_array_equal(b.hi[k], sc.positions[rows].astype(np.float64).max(axis=0))
        assert b.max_scale[k] == pytest.approx(float(np.exp(sc.scales[rows].astype(np.float64).max())), rel=1e-12)
    # a store's bounds (written by the import, merged over its parts) are the scene's, and the pass over
    # the tiles (for stores written before the import wrote them) gives the same
    from qg_dist.store.label_bounds import store_label_bounds

    s = st.label_bounds()
    assert st.store.instance_bounds() is not None
    again = store_label_bounds(st.store)
    np.testing.assert_array_equal(again.lo, s.lo)
    np.testing.assert_array_equal(again.max_scale, s.max_scale)
    np.testing.assert_array_equal(s.labels, b.labels)
    np.testing.assert_array_equal(s.lo, b.lo)
    np.testing.assert_array_equal(s.hi, b.hi)
    np.testing.assert_allclose(s.max_scale, b.max_scale, rtol=1e-12)
    # merging pieces gives the whole; selecting labels that do not exist gives nothing
    half = len(lab) // 2
    parts = [LabelBounds.of_rows(lab[:half], sc.positions[:half], sc.scales[:half]),
             LabelBounds.of_rows(lab[half:], sc.positions[half:], sc.scales[half:])]
    m = LabelBounds.merge(parts)
    np.testing.assert_array_equal(m.lo, b.lo)
    np.testing.assert_array_equal(m.max_scale, b.max_scale)
    assert len(b.select([10**6, -1])[2]) == 0 and len(b.select([int(b.labels[0])])[2]) == 1


def test_footprint_holds_every_pixel_the_instance_draws(city):
    mem, _, cams = city
    b = mem.label_bounds()
    ids = [int(x) for x in b.labels]
    spec = LabelSets(tuple((i,) for i in ids[:32]))
    checked = 0
    for cam in cams[::5]:
        r = mem.render(cam, channels=spec)
        for c, (i,) in enumerate(spec.sets):
            drawn = r.feature[..., c] > 0
            inside = rect_mask(labels_footprint(b, [i], cam), cam.width, cam.height)
            assert not (drawn & ~inside).any(), (cam.name, i)
            checked += int(drawn.any())
    assert checked > 20


@pytest.mark.parametrize("which", ["scene", "store"])
def test_windowed_masks_equal_the_full_frame_render(city, which):
    mem, st, cams = city
    source = mem if which == "scene" else st
    ids = [int(x) for x in mem.label_bounds().labels]
    spec = LabelSets(tuple((i,) for i in ids[:6]) + (tuple(ids[6:12]),))
    views = list(range(0, len(cams), 4))
    full = []
    for i in views:
        r = source.render(cams[i], channels=spec)
        full.append(coverage_masks(r.feature, r.alpha, spec.n))
    assert sum(int(m.sum()) for m in full) > 500
    ex = LocalExecutor(source, Config())
    for c in spec.chunks(1):  # one set at a time: each its own window
        got = ex.render_masks(cams, views, c)
        k = spec.sets.index(c.sets[0])
        for m, f in zip(got, full):
            np.testing.assert_array_equal(m[0], f[k])
    rep = ex.report()
    assert rep["mask_pixels_drawn"] < 0.5 * rep["mask_pixels_of_frames"]  # the windows, not the frames
    nowhere = [i for i in range(len(cams)) if spec_window(source, LabelSets(((ids[0],),)), cams[i]) is None]
    for m in ex.render_masks(cams, nowhere[:3], LabelSets(((ids[0],),))):
        assert not m.any()


def test_recorded_drawn_blocks_narrow_the_tiles_read(city, tmp_path):
    from qg_dist.run.cache import RunCache
    from qg_dist.sortlast.render import tiles_reaching
    from qg_dist.sources.label_window import tiles_in_window, window_camera

    _, st, cams = city
    ids = [int(x) for x in st.label_bounds().labels]
    spec = LabelSets(tuple((i,) for i in ids[2:8]))
    views = list(range(0, len(cams), 4))
    ex = LocalExecutor(st, Config())
    rendered = ex.render_views(cams, views, channels=spec)
    # the run cache keeps them with the view
    cache = RunCache(tmp_path / "c", st.identity(), backend="cpu")
    cache.put_view(rendered[0])
    back = cache.view(rendered[0].index, rendered[0].camera).drawn
    np.testing.assert_array_equal(back.tiles, rendered[0].drawn.tiles)
    np.testing.assert_array_equal(back.bits, rendered[0].drawn.bits)
    assert back.grid == rendered[0].drawn.grid
    fewer = 0
    for c in spec.chunks(1):
        k = spec.sets.index(c.sets[0])
        got = ex.render_masks(cams, views, c, drawn=[v.drawn for v in rendered])
        for v, m in zip(rendered, got):
            np.testing.assert_array_equal(m[0], v.channel_masks[k])
            rect = spec_window(st, c, v.camera)
            if rect is None:
                continue
            only = set(tiles_in_window(v.drawn, rect).tolist())
            reach = set(np.flatnonzero(tiles_reaching(st.store.index, st.store.clip_boxes,
                                                      window_camera(v.camera, rect))).tolist())
            assert only <= reach
            fewer += len(only) < len(reach)
    assert fewer > 0


def test_block_recorder_marks_the_blocks_a_partial_covered():
    from qg_dist.sortlast.composite import TilePartial, empty_partial
    from qg_dist.sortlast.drawn_blocks import BLOCK, BlockRecorder, DrawnBlocks

    H, W = 50, 70  # 4 x 5 blocks, the last ones partial
    rec = BlockRecorder(H, W)
    p = empty_partial(20, 30)
    p.transmittance[3, 4] = 0.5  # pixel (x 44, y 18) of the frame: block (1, 2)
    p.transmittance[19, 29] = 0.99  # pixel (x 69, y 34): block (2, 4)
    rec.add(TilePartial(7, (40, 15, 70, 35), p))
    rec.add(None)
    rec.add(TilePartial(3, (0, 0, 30, 20), empty_partial(20, 30)))  # drew nothing
    d = rec.result()
    assert d.grid == (4, 5) and d.tiles.tolist() == [7, 3]
    b = d.blocks()
    assert np.flatnonzero(b[0]).tolist() == [1 * 5 + 2, 2 * 5 + 4] and not b[1].any()
    assert d.meeting((44, 18, 45, 19)).tolist() == [7]
    assert d.meeting((2 * BLOCK, BLOCK, 3 * BLOCK, 2 * BLOCK)).tolist() == [7]  # the block, exactly
    assert d.meeting((0, 0, 2 * BLOCK, 50)).tolist() == []  # beside it, nothing
    assert d.meeting(None).tolist() == []
    again = DrawnBlocks.from_arrays(d.to_arrays())
    np.testing.assert_array_equal(again.bits, d.bits)
    assert DrawnBlocks.from_arrays({}) is None


def test_splat_hits_kernel_matches_its_reference(city):
    from qg_dist.sortlast.cull import splat_hits
    from qg_dist.sortlast.footprint import splat_boxes
    from qg_dist.sortlast.render import crop_camera

    mem, _, cams = city
    sc = mem.scene
    for cam in cams[::7]:
        for c in (cam, crop_camera(cam, (30, 20, 61, 45))):
            fast = splat_hits(sc.positions, sc.scales, c)
            np.testing.assert_array_equal(fast, splat_boxes(sc.positions, sc.scales, c)[0])
            assert 0 < fast.sum() < len(sc) or c is cam


def test_a_culled_tile_draws_the_window_as_the_whole_tile_does(city):
    from qg_dist.render.channels import LabelSets
    from qg_dist.sortlast.cull import cull_tile
    from qg_dist.sortlast.render import crop_camera, render_tile, window_tile
    from qg_dist.sources.store import tile_channel_rows

    _, st, cams = city
    spec = LabelSets(((2,), (3, 4)))
    compared = 0
    for t in range(0, st.store.n_tiles, 2):
        tile = st.store.load_tile(t)
        feats = tile_channel_rows(st.store, tile, spec)
        for cam in cams[::9]:
            win = crop_camera(cam, (40, 25, 100, 70))
            whole = render_tile(tile, win, features=feats)
            sub = cull_tile(tile, win)
            assert sub is None or len(sub) + len(sub.ghosts) < len(tile) + len(tile.ghosts)
            fresh = st.store.load_tile(t)  # nothing prepared: the culled path
            cut = window_tile(fresh, win)
            assert (cut is None) == (sub is None) and (cut is None or cut.part)
            part = None if cut is None else render_tile(cut, win, features=tile_channel_rows(st.store, cut, spec))
            if whole is None or part is None:
                assert part is None or not (part.partial.transmittance < 1).any()
                continue
            def frame(tp, attr, fill):  # the window's pixels: the identity outside the partial's rect
                arr = getattr(tp.partial, attr)
                out = np.full((win.height, win.width) + arr.shape[2:], fill, arr.dtype)
                x0, y0, x1, y1 = tp.rect
                out[y0:y1, x0:x1] = arr
                return out
            for attr, fill in (("transmittance", 1.0), ("color", 0.0), ("feature", 0.0), ("max_weight", 0.0),
                               ("max_id", -1)):
                np.testing.assert_array_equal(frame(whole, attr, fill), frame(part, attr, fill))
            compared += 1
    assert compared > 5


def test_ghost_labels_are_stored_and_equal_the_owners_labels(city):
    from qg_dist.sources.store import tile_draw_labels
    from qg_dist.store.gather import gather_labels

    _, st, _ = city
    store = st.store
    assert store.attrs.get("ghost_labels") is True
    checked = 0
    for t in range(store.n_tiles):
        tile = store.load_tile(t)
        if len(tile.ghost_index) == 0:
            continue
        np.testing.assert_array_equal(tile.ghost_labels, gather_labels(store, tile.ghost_index))
        looked_up = tile_draw_labels(store, tile, None)
        tile.ghost_labels = None  # a store written before: the lookup through the owners gives the same
        np.testing.assert_array_equal(tile_draw_labels(store, tile, None), looked_up)
        checked += 1
    assert checked >= 3
