"""The kd front-to-back order is a visibility order of the cells, and it is what makes the composite right."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.store.kdtree import build_kdtree
from qg_dist.store.order import camera_order, front_to_back
from qg_dist.store.tile import split_scene
from qg_dist.sortlast.render import render_tiled

from test_tiles_render import outside_camera, random_scene, render  # noqa: E402 (same folder)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(2, 300), k=st.integers(1, 40), inside=st.booleans())
def test_rays_never_enter_an_earlier_cell_after_a_later_one(seed, n, k, inside):
    """Walk rays from the eye through space (cells extend past the root box) and record the rank, in the
    kd order for that eye, of the cell under each sample: along every ray the ranks never decrease."""
    rng = np.random.default_rng(seed)
    pos = (rng.normal(size=(n, 3)) * rng.uniform(0.2, 3, 3)).astype(np.float32)
    tree = build_kdtree(pos, k)
    eye = rng.uniform(-1, 1, 3) * (1 if inside else 8)
    rank = np.empty(tree.n_tiles, np.int64)
    rank[front_to_back(tree, eye)] = np.arange(tree.n_tiles)
    dirs = rng.normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    t = np.linspace(0, 25, 1500)
    pts = eye + dirs[:, None, :] * t[None, :, None]  # [rays, samples, 3]
    cells = tree.route(pts.reshape(-1, 3), np.zeros(pts.shape[0] * pts.shape[1], np.int64))
    ranks = rank[cells].reshape(len(dirs), len(t))
    assert np.all(np.diff(ranks, axis=1) >= 0)


def test_order_is_a_permutation_and_starts_with_the_eyes_cell():
    pos = np.random.default_rng(0).normal(size=(500, 3)).astype(np.float32)
    tree = build_kdtree(pos, 30)
    for eye in ([0.1, 0.2, -0.3], [5, 5, 5], [-3, 0, 1]):
        order = front_to_back(tree, eye)
        assert sorted(order.tolist()) == list(range(tree.n_tiles))
        assert order[0] == tree.route(np.array([eye], np.float32), np.zeros(1, np.int64))[0]


def test_kd_order_composites_far_closer_to_the_single_pass_than_other_orders():
    err = {"kd": 0.0, "random": 0.0, "reversed": 0.0}
    same = {"kd": [], "random": [], "reversed": []}
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        scene = random_scene(rng, 900)
        tree, index, tiles = split_scene(scene, 70)
        by_id = {t.id: t for t in tiles}
        cam = outside_camera(rng)
        mono = render(scene, cam)
        kd = camera_order(tree, cam)
        for name, order in (("kd", kd), ("random", rng.permutation(tree.n_tiles)), ("reversed", kd[::-1])):
            comp = render_tiled(tree, index, by_id.__getitem__, cam, order=order)
            err[name] += float(np.mean((comp.color - mono.color) ** 2))
            cov = (mono.max_id >= 0) | (comp.max_id >= 0)
            same[name].append(np.mean(comp.max_id[cov] == mono.max_id[cov]))
    assert err["kd"] * 30 < err["random"] and err["random"] < err["reversed"]
    assert np.mean(same["kd"]) >= 0.98 > np.mean(same["random"]) + 0.05
