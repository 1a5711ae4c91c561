"""Multi-view mask consistency (qg_dist/query/consistency.py): projection, the views that vote, occlusion."""

from __future__ import annotations

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.query.consistency import consistency, covering, project_pixels, view_mask


def _cam(name, eye):
    return Camera.look_at(name, eye, (0, 0, 0), width=64, height=48, fov_x_deg=60)


def test_projection_matches_the_camera_model_and_flags_what_is_out_of_frame():
    cam = _cam("a", (0, -6, 0))
    pts = np.array([[0.0, 0, 0], [0, 0, 100], [0, -7, 0]])  # centre, far above (out of frame), behind
    i, j, ok = project_pixels(pts, cam)
    assert ok.tolist() == [True, False, False]
    assert (i[0], j[0]) == (int(np.floor(cam.ppx)), int(np.floor(cam.ppy)))  # the look-at point: the centre
    off = np.array([[1.0, 0, 0]])  # 1 unit right of it at depth 6: fx / 6 pixels right of the centre
    i2, j2, _ = project_pixels(off, cam)
    assert i2[0] == int(np.floor(cam.ppx + cam.fx / 6)) and j2[0] == j[0]


def test_an_object_in_its_masks_passes_a_blob_piece_does_not_and_hidden_views_abstain():
    rng = np.random.default_rng(0)
    obj = rng.normal(0, 0.15, (40, 3))
    other = rng.normal((0, 0, 1.2), 0.1, (10, 3))  # a piece of something else on top of it
    ids = np.arange(50)
    pts = np.concatenate([obj, other])
    views = []
    for k, eye in enumerate([(0, -6, 0.5), (6, 0, 0.5), (-6, 0, 0.5), (0, 6, 0.5), (4, -4, 2)]):
        cam = _cam(f"v{k}", eye)
        i, j, ok = project_pixels(obj, cam)
        mask = np.zeros((48, 64), bool)
        mask[j[ok], i[ok]] = True  # the object's mask: where its centres land
        visible = ids if k != 4 else ids[:20]  # view 4 shows only half the object (the rest is hidden)
        views.append(view_mask(cam, mask, 1, 1.0, ids[:40], visible))
    blob = np.zeros((48, 64), bool)
    blob[:5, :5] = True  # a view whose mask is a blob elsewhere: it does not show the object
    views.append(view_mask(_cam("b", (0, -6, 3)), blob, 1, 1.0, np.zeros(0, np.int64), ids))
    voting = covering(views, ids[:40])
    assert len(voting) == 5  # the blob view does not vote on this instance
    s = consistency(ids, pts, voting)
    assert (s[:40] >= 0.99).all() and (s[40:] <= 0.2).all()
    hidden = np.array([100])  # a Gaussian no voting view shows: votes wherever it lands in frame
    assert consistency(hidden, np.zeros((1, 3)), voting)[0] == 1.0
    assert np.isnan(consistency(hidden, np.array([[50.0, 50, 50]]), voting)[0])  # seen by none: no evidence


def test_auto_completion_hull_is_the_box_only_for_an_instance_few_views_show():
    from qg_dist.config import QueryConfig
    from qg_dist.query.consistency import ViewMask
    from qg_dist.query.lift import Votes
    from qg_dist.query.pipeline import Evidence

    core = np.arange(100, 140, dtype=np.int64)
    cam = None  # hull_for only counts the views whose mask the core wins pixels in

    def views(n_showing: int, n_other: int) -> list:
        shows = [ViewMask(cam, np.zeros((2, 2), bool), 1.0, core[::2], core) for _ in range(n_showing)]
        other = [ViewMask(cam, np.zeros((2, 2), bool), 1.0, np.arange(5, dtype=np.int64), core)
                 for _ in range(n_other)]
        return shows + other

    empty = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    cfg = QueryConfig()
    assert cfg.completion_hull == "auto" and cfg.completion_few_views == 4
    few = Evidence(empty, [], 4, views(4, 10))  # 10 more views with masks elsewhere do not count
    many = Evidence(empty, [], 5, views(5, 0))
    assert few.hull_for(core, cfg) == "box"
    assert many.hull_for(core, cfg) == "convex"
    fixed = QueryConfig(completion_hull="voxel")
    assert few.hull_for(core, fixed) == "voxel" and many.hull_for(core, fixed) == "voxel"


def test_a_core_too_small_to_cluster_is_not_completed():
    """Clustering returns at most min_samples points unjudged: a hull over three Gaussians, one of them far
    off, would take in everything between them; a larger core is completed as before."""
    from qg_dist.config import QueryConfig
    from qg_dist.query.lift import Votes
    from qg_dist.query.pipeline import Evidence, complete
    from qg_dist.query.positions import as_positions

    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 100, (5000, 3))  # a scene's worth of Gaussians between the far-apart points
    pos[:40] = rng.normal(10, 0.5, (40, 3))  # an object
    pos[40] = [90, 90, 90]  # far behind it
    positions = as_positions(pos.astype(np.float32))
    empty = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    cfg = QueryConfig()
    ev = Evidence(empty, [], 0, [])
    tiny = np.array([0, 1, 40], np.int64)
    assert np.array_equal(complete(positions, [tiny], ev, cfg)[0], tiny)
    core = np.arange(0, 40, 2, dtype=np.int64)  # 20 > min_samples: the box of the object adds the rest of it
    got = complete(positions, [core], ev, cfg)[0]
    assert np.isin(np.arange(40), got).mean() > 0.7 and len(got) < 200


def test_group_covering_equals_covering_for_cores_inside_disjoint_groups():
    from qg_dist.query.consistency import GroupCovering, ViewMask

    rng = np.random.default_rng(3)
    ids = rng.permutation(5000).astype(np.int64)
    groups = [np.sort(ids[a:b]) for a, b in ((0, 800), (800, 1000), (1000, 3000), (3000, 3004))]
    views = [ViewMask(None, np.zeros((2, 2), bool), 1.0,
                      np.sort(rng.choice(6000, rng.integers(0, 900), replace=False)).astype(np.int64),
                      np.zeros(0, np.int64)) for _ in range(40)]
    gc = GroupCovering(views, groups)
    for k, g in enumerate(groups):
        for frac in (1.0, 0.3, 0.02):
            core = np.sort(rng.choice(g, max(1, int(frac * len(g))), replace=False))
            want = covering(views, core)
            got = gc.covering(k, core)
            assert [id(v) for v in got] == [id(v) for v in want]
    assert any(len(gc.covering(k, g)) for k, g in enumerate(groups))


def test_the_world_up_comes_from_every_query_view_not_only_those_with_a_mask():
    """One aerial view pitched 45 degrees down shows the instance: its own image up is tilted 45 degrees, and
    a roof's support column along it runs diagonally through the scene. The query's other views (no mask
    for this instance) fix the up; with no other camera known, the mask views' estimate is what is left."""
    from qg_dist.cameras.model import Camera
    from qg_dist.query.consistency import ViewMask
    from qg_dist.query.lift import Votes
    from qg_dist.query.pipeline import Evidence

    def aerial(name, x, y):
        return Camera.look_at(name, (x, y, 60.0), (0.0, 0.0, 0.0), width=64, height=48, fov_x_deg=60)

    cams = [aerial("a", -60.0, 0.0), aerial("b", 0.0, -60.0), aerial("c", 60.0, 30.0)]
    empty = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    shows = [ViewMask(cams[0], np.zeros((48, 64), bool), 1.0, np.arange(3), np.arange(3))]
    alone = Evidence(empty, [], 1, shows).up()
    assert float(alone @ [0, 0, 1]) < 0.8  # the camera's own up: tilted towards it
    every = Evidence(empty, [], 1, shows, cams).up()
    np.testing.assert_allclose(every, [0, 0, 1], atol=1e-6)


def test_a_view_casts_no_out_vote_where_what_it_shows_lies_in_front_of_a_gaussian_it_does_not_show():
    from qg_dist.query.candidates import ViewCandidates, winner_depth
    from qg_dist.query.positions import ArrayPositions
    from qg_dist.query.views import RenderedView

    # a camera looking north (+y) at a building's top (y = 0, z 1..2) over a wall across the street
    # (y = -2, z 0..1): the building's lower half lies behind the wall; to the right of it, open ground
    cam = Camera.look_at("v", (0, -8, 1), (0, 0, 1), width=64, height=48, fov_x_deg=60)
    H, W = 48, 64
    wall = np.stack(np.meshgrid(np.linspace(-3, 0.5, 40), [-2.0], np.linspace(0, 1.0, 12)), -1).reshape(-1, 3)
    top = np.stack(np.meshgrid(np.linspace(-1, 1, 20), [0.0], np.linspace(1.1, 2, 10)), -1).reshape(-1, 3)
    ground = np.stack(np.meshgrid(np.linspace(0.8, 3, 20), np.linspace(2, 6, 20), [0.0]), -1).reshape(-1, 3)
    pts = np.concatenate([wall, top, ground])  # ids 0..479 wall, 480..679 top, 680.. ground
    # the view's max-weight map: each pixel's nearest point (a z-buffer of the centres)
    i, j, ok = project_pixels(pts, cam)
    z = pts @ cam.R[2] + cam.t[2]
    max_id = np.full((H, W), -1, np.int64)
    best = np.full((H, W), np.inf)
    for k in np.argsort(-z):
        if ok[k]:
            max_id[j[k], i[k]], best[j[k], i[k]] = k, z[k]
    view = RenderedView(0, cam, np.zeros((H, W, 3), np.float32), max_id, np.ones((H, W), np.float32))
    positions = ArrayPositions(pts.astype(np.float32))
    depth = winner_depth(view, positions)
    from scipy.ndimage import maximum_filter

    far = maximum_filter(best, size=3, mode="nearest")  # the farthest winner of each pixel's 3x3 (inf: none)
    assert np.array_equal(np.isinf(depth), np.isinf(far))
    np.testing.assert_allclose(depth[np.isfinite(far)].astype(np.float64), far[np.isfinite(far)], rtol=1e-3)

    mask = np.isin(max_id, np.arange(480, 680))  # the building's modal mask: its top, where the view shows it
    c = ViewCandidates.of_view(view, mask)
    c.totals.depth = depth
    hidden_wall = np.array([[-0.5, 0.0, 0.5]])  # the building's lower wall: behind the wall across the street
    beside = np.array([[1.4, 0.0, 0.5]])  # a point beside the building, in front of the open ground
    ids = np.array([10_000, 10_001])
    both = np.concatenate([hidden_wall, beside])
    hi, hj, hok = project_pixels(both, cam)
    assert hok.all() and not mask[hj, hi].any()  # both land outside the mask
    assert max_id[hj[0], hi[0]] < 480 and max_id[hj[1], hi[1]] >= 680  # on the wall; on the ground
    blind = consistency(ids, both, [c.view_mask(depth_margin=0.01)])
    aware = consistency(ids, both, [c.view_mask(depth_margin=0.01)], occlusion=True)
    assert np.array_equal(consistency(ids, both, [c.view_mask()], occlusion=True), blind, equal_nan=True)
    assert blind.tolist() == [0.0, 0.0]  # without the depth: both voted out
    assert np.isnan(aware[0]) and aware[1] == 0.0  # behind the wall: no evidence; in front of the ground: out


def test_a_query_seen_from_one_view_gets_the_walls_that_view_hides_behind_another_wall():
    """The whole reducer (qg_dist/query/pipeline.py), one view: a building's facade whose lower half stands
    behind a wall across the street. Its box and support column take the hidden half; without the occlusion
    test the one view votes it out (it projects onto the wall, outside the building's mask); with it on
    (the default, few-views: one view shows the instance) it stays, and the ground under it stays out."""
    import dataclasses

    from qg_dist.config import QueryConfig
    from qg_dist.query.candidates import ViewCandidates, ViewTotals
    from qg_dist.query.pipeline import reduce_query
    from qg_dist.query.positions import ArrayPositions
    from qg_dist.query.views import RenderedView

    def grid(xs, ys, zs):
        return np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)

    H, W = 72, 96
    cam = Camera.look_at("v", (0, -8, 1), (0, 0, 1), width=W, height=H, fov_x_deg=60)
    wall = grid(np.linspace(-3, 3, 61), [-2.0], np.linspace(0, 1.0, 11))  # across the street, 1 m high
    top = grid(np.linspace(-1, 1, 21), [0.0], np.linspace(1.1, 2.0, 10))  # the facade above the wall
    low = grid(np.linspace(-1, 1, 21), [0.0], np.linspace(0.1, 1.0, 10))  # the facade behind the wall
    ground = grid(np.linspace(-1, 1, 41), [0.0], [0.0])
    pts = np.concatenate([wall, top, low, ground])
    building = np.arange(len(wall), len(wall) + len(top) + len(low))
    hidden = building[len(top):]
    i, j, ok = project_pixels(pts, cam)
    z = pts @ cam.R[2] + cam.t[2]
    max_id = np.full((H, W), -1, np.int64)
    best = np.full((H, W), np.inf)
    for k in np.argsort(-z):  # far to near, each centre a 3x3 splat: the nearest wins a pixel
        if ok[k]:
            r0, r1, c0, c1 = max(j[k] - 1, 0), min(j[k] + 2, H), max(i[k] - 1, 0), min(i[k] + 2, W)
            nearer = best[r0:r1, c0:c1] > z[k]
            max_id[r0:r1, c0:c1][nearer] = k
            best[r0:r1, c0:c1][nearer] = z[k]
    assert not np.isin(max_id, hidden).any()  # the view shows none of the lower half
    view = RenderedView(0, cam, np.zeros((H, W, 3), np.float32), max_id, np.ones((H, W), np.float32))
    positions = ArrayPositions(pts.astype(np.float32))
    cands = [ViewCandidates.of_view(view, np.isin(max_id, building), ViewTotals.of_view(view, positions), band=1)]

    def found(mode):
        res = reduce_query(positions, "building", cands, dataclasses.replace(QueryConfig(), occlusion_votes=mode))
        return res.instances[0].ids

    off, on = found("off"), found(QueryConfig().occlusion_votes)
    assert np.isin(off, building).all() and not np.isin(hidden, off).any()
    np.testing.assert_array_equal(on, building)  # the whole facade, no wall, no ground
