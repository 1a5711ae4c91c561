"""Lifting, votes, degradations, slugs, completion: the small pieces of the query pipeline."""

import numpy as np
import pytest

from qg_dist.query.complete import complete_instance, contradicted, hull_members
from qg_dist.query.lift import Votes, merge_votes, view_votes
from qg_dist.query.views import query_view_indices
from qg_dist.segment.degrade import Degradation
from qg_dist.util.slug import slugify


def test_votes_are_algorithm_1():
    max_id = np.array([[2, 2, -1], [3, 7, 7]])
    mask = np.array([[True, False, True], [True, True, False]])
    v = view_votes(max_id, mask)
    assert v.ids[v.inside > 0].tolist() == [2, 3, 7]  # -1 (no Gaussian) never votes
    with pytest.raises(ValueError):
        view_votes(max_id, mask[:1])


def test_votes_count_inside_and_outside_and_merge():
    max_id = np.array([[3, 3, -1], [7, 2, 2]])
    mask = np.array([[True, False, True], [True, True, False]])
    v = view_votes(max_id, mask)
    assert v.ids.tolist() == [2, 3, 7] and v.inside.tolist() == [1, 1, 1] and v.outside.tolist() == [1, 1, 0]
    m = merge_votes([v, view_votes(max_id, np.ones_like(mask))])
    assert m.ids.tolist() == [2, 3, 7] and m.inside.tolist() == [3, 3, 2] and m.outside.tolist() == [1, 1, 0]
    assert merge_votes([]).ids.size == 0


def test_query_views_skip_held_out_and_thin_evenly():
    assert query_view_indices(17) == [i for i in range(17) if i % 8]
    assert query_view_indices(10, holdout_every=0) == list(range(10))
    sub = query_view_indices(48, limit=6)
    assert len(sub) == 6 and all(i % 8 for i in sub) and sub[0] == 1 and sub[-1] == 47


def test_degradations_are_seeded_and_do_what_they_say():
    mask = np.zeros((64, 64), bool)
    mask[20:40, 20:40] = True
    assert Degradation().apply(mask, 0, "x") is mask
    dil = Degradation(dilate=2).apply(mask, 0, "x")
    assert dil.sum() == 24 * 24 and dil[mask].all()
    assert Degradation(erode=2).apply(mask, 0, "x").sum() == 16 * 16
    drops = [Degradation(drop=0.5, seed=1).apply(mask, i, "x").any() for i in range(200)]
    assert 60 < sum(drops) < 140
    b1 = Degradation(blobs=3, seed=4).apply(mask, 5, "q")
    assert (b1 & ~mask).any() and np.array_equal(b1, Degradation(blobs=3, seed=4).apply(mask, 5, "q"))
    assert not np.array_equal(b1, Degradation(blobs=3, seed=5).apply(mask, 5, "q"))


@pytest.mark.parametrize("text", ["red car", "../../etc/passwd", "a/b\\c", "東京タワー", "", " ", "." * 500,
                                  "x" * 10_000, "café", "\x00nul", "CON"])
def test_slugs_are_safe_and_distinct(text):
    s = slugify(text)
    assert s and "/" not in s and "\\" not in s and s not in (".", "..") and len(s) <= 80
    assert all(c.isascii() and (c.isalnum() or c == "-") for c in s)
    assert slugify(text + "!") != s or text.strip() == ""


def test_completion_adds_hidden_gaussians_inside_the_hull_but_not_contradicted_ones():
    rng = np.random.default_rng(0)
    # a closed box surface (the Gaussians that won pixels) and interior Gaussians that never did
    u = rng.uniform(0, 1, (4000, 2))
    faces = []
    for axis in range(3):
        for side in (0.0, 1.0):
            f = np.insert(u, axis, side, axis=1)
            faces.append(f)
    surface = np.concatenate(faces)
    interior = rng.uniform(0.2, 0.8, (500, 3))
    outside = rng.uniform(2.0, 3.0, (300, 3))
    ground = np.c_[rng.uniform(0, 1, (200, 2)), np.full(200, -0.01)]  # just under the box, seen elsewhere
    pos = np.concatenate([surface, interior, outside, ground])
    core = np.arange(len(surface))
    ground_ids = np.arange(len(pos) - 200, len(pos))
    votes = Votes(ground_ids, np.zeros(200, np.int64), np.full(200, 5, np.int64))
    got = complete_instance(pos, core, votes, resolution=32, dilate=1)
    interior_ids = np.arange(len(surface), len(surface) + 500)
    assert np.isin(interior_ids, got).all()
    assert not np.isin(np.arange(len(surface) + 500, len(pos) - 200), got).any()
    assert not np.isin(ground_ids, got).any()
    assert contradicted(np.array([ground_ids[0], 0]), votes).tolist() == [True, False]
    assert hull_members(np.empty((0, 3)), pos).sum() == 0


def test_sparse_view_candidates_equal_plain_votes():
    from qg_dist.cameras.model import Camera
    from qg_dist.query.views import RenderedView

    rng = np.random.default_rng(0)
    max_id = rng.integers(-1, 50, (30, 40))
    view = RenderedView(1, Camera.look_at("a", (0, -5, 0), (0, 0, 0), width=40, height=30), np.zeros((30, 40, 3)),
                        max_id, np.zeros((30, 40), np.float32))
    from qg_dist.query.candidates import ViewCandidates

    for k in range(3):
        mask = rng.random((30, 40)) < 0.3
        if k == 2:
            mask[:] = False
        a = view_votes(max_id, mask)
        c = ViewCandidates.of_view(view, mask)  # sparse, what a batch keeps and the run cache persists
        assert c.has_mask == bool(mask.any()) and (c.mask == mask).all()
        for f in ("ids", "inside", "outside"):
            np.testing.assert_array_equal(getattr(a, f), getattr(c.votes(), f))


def test_boundary_band_is_the_ring_just_outside_the_mask():
    from qg_dist.query.lift import auto_band, boundary_band

    mask = np.zeros((12, 14), bool)
    mask[4:7, 5:9] = True
    ring = boundary_band(mask, 2)
    assert not (ring & mask).any()
    assert ring.sum() == (3 + 4) * (4 + 4) - 12  # the mask grown by a 5x5 square, minus the mask
    assert not boundary_band(mask, 0).any() and not boundary_band(np.zeros_like(mask), 3).any()
    assert auto_band(320, 240) == 2 and auto_band(960, 540) == 6 and auto_band(1920, 1080) == 12


def test_band_pixels_are_no_evidence_against_and_thin_masks_weigh_nothing():
    from qg_dist.cameras.model import Camera
    from qg_dist.query.candidates import ViewCandidates
    from qg_dist.query.lift import negative_weight
    from qg_dist.query.views import RenderedView

    max_id = np.full((20, 20), 9)
    max_id[5:15, 5:15] = 1  # Gaussian 1 covers a 10x10 square, 9 the rest
    max_id[5:15, 15:17] = 1  # ... and a 2-pixel strip beside it
    view = RenderedView(0, Camera.look_at("a", (0, -5, 0), (0, 0, 0), width=20, height=20), np.zeros((20, 20, 3)),
                        max_id, np.zeros((20, 20), np.float32))
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    plain = ViewCandidates.of_view(view, mask, band=0).votes()
    banded = ViewCandidates.of_view(view, mask, band=2).votes()
    assert plain.outside[plain.ids == 1][0] == 20 and banded.outside[banded.ids == 1][0] == 0
    assert banded.inside[banded.ids == 1][0] == 100
    # a mask that is all boundary (a 2-pixel line with a 2-pixel band) says nothing about what lies beyond it
    line = np.zeros((20, 20), bool)
    line[10:12, 2:18] = True
    assert negative_weight(line, 2) == 0.0 and negative_weight(mask, 2) == 1.0
    assert 0.0 < negative_weight(mask, 3) < 1.0  # 4 erosions leave it non-empty: radius 4 against a band of 3
    assert ViewCandidates.of_view(view, line, band=2).votes().outside.max() == 0


def test_box_completion_takes_the_oriented_box_of_a_rotated_shell():
    """The oriented box of an open shell (a cuboid's top and one side, seen from few views) holds the shell,
    reaches the cuboid's hidden far underside (which the shell's convex hull cuts off), moves with the scene
    (same members after a rotation and a shift) and takes nothing far outside the cuboid."""
    from qg_dist.query.complete import box_members, convex_members

    rng = np.random.default_rng(3)
    top = rng.uniform(0, 1, (400, 3)) * [4, 2, 0] + [0, 0, 1]
    side = rng.uniform(0, 1, (200, 3)) * [4, 0, 1]
    shell = np.concatenate([top, side])
    under = np.array([[2.0, 1.8, 0.1]])  # the underside, far from the seen side
    outside = rng.uniform(-1, 1, (500, 3)) + [2, 1, 0.5]
    outside = outside[np.max(np.abs(outside - [2, 1, 0.5]) / [2.8, 1.8, 1.3], axis=1) > 1]  # well outside
    cand = np.concatenate([under, shell, outside])
    got = box_members(shell, cand, margin=0.05)
    assert got[0] and got[1:1 + len(shell)].all() and not got[1 + len(shell):].any()
    assert not convex_members(shell, under, margin=0.05)[0]  # what the box adds over the convex hull

    # a cuboid's whole surface rotated in the scene: boxed on its own axes (its principal axes), not on the
    # scene's, so a point just past its end is out although the scene-axes box would take it
    c, s = np.cos(0.5), np.sin(0.5)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    size = np.array([4.0, 2.0, 1.0])
    faces = rng.uniform(0, 1, (3000, 3)) * size
    axis = rng.integers(0, 3, len(faces))  # each point pushed onto one of the two faces across that axis
    faces[np.arange(len(faces)), axis] = np.where(rng.random(len(faces)) < 0.5, 0.0, size[axis])
    probe = np.array([[4.3, 1.0, 0.5], [3.9, 1.0, 0.5], [2.0, 2.4, 0.5]])  # past the end, inside, past a side
    inside = box_members(faces @ rot.T, probe @ rot.T, margin=0.05)
    assert inside.tolist() == [False, True, False]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_convex_members_by_facet_planes_equals_the_delaunay_reference(seed):
    from qg_dist.query.complete import convex_members, convex_members_delaunay

    rng = np.random.default_rng(seed)
    core = rng.normal(size=(rng.integers(5, 3000), 3)) * [3.0, 1.0, 0.5] + rng.normal(size=3) * 10
    cand = rng.uniform(core.min(0) - 1, core.max(0) + 1, (20_000, 3))
    for margin in (0.0, 0.2):
        fast = convex_members(core, cand, margin=margin)
        ref = convex_members_delaunay(core, cand, margin=margin)
        assert fast.any() and not fast.all()
        assert np.array_equal(fast, ref)


def test_under_completion_takes_a_canopys_hidden_underside_not_what_is_below_it():
    """A tree on a ground plane: a dome canopy (radius 4 at 6 m, its skirt down to 5.9 m) over a flat
    underside disc and a filled interior, on a trunk. The views saw the dome and the skirt (the core). Under
    that surface and above its lowest point: the underside and the interior. Not the trunk, the ground, a
    bench beside it (all below the whole core: the views saw those and the masks judge them), not a bird
    above. The column under the core's lowest point (support_members) takes none of the underside."""
    from qg_dist.query.complete import support_members, under_members

    rng = np.random.default_rng(4)
    ground = np.column_stack([rng.uniform(-20, 20, 40000), rng.uniform(-20, 20, 40000), rng.normal(0, 0.02, 40000)])
    d = rng.normal(size=(20000, 3))
    d[:, 2] = np.abs(d[:, 2])
    dome = 4.0 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.0, 0.0, 6.0]
    a = rng.uniform(0, 2 * np.pi, 3000)
    skirt = np.column_stack([4.0 * np.cos(a), 4.0 * np.sin(a), rng.uniform(5.9, 6.0, 3000)])
    r, a = 3.4 * np.sqrt(rng.uniform(0, 1, 4000)), rng.uniform(0, 2 * np.pi, 4000)  # in from the skirt
    underside = np.column_stack([r * np.cos(a), r * np.sin(a), np.full(4000, 6.0)])
    interior = (dome[:3000] - [0.0, 0.0, 6.0]) * 0.6 + [0.0, 0.0, 6.05]  # inside the dome, above 6 m
    trunk = np.column_stack([rng.normal(0, 0.15, 1500), rng.normal(0, 0.15, 1500), rng.uniform(0.1, 5.8, 1500)])
    bench = np.column_stack([rng.uniform(5, 6.5, 400), rng.uniform(-0.5, 0.5, 400), rng.uniform(0.1, 0.8, 400)])
    bird = np.array([[0.0, 0.0, 14.0]])
    core = np.concatenate([dome, skirt])
    hidden = np.concatenate([underside, interior])
    cand = np.concatenate([hidden, ground, trunk, bench, bird])
    up = np.array([0.0, 0.0, 1.0])
    got = under_members(core, cand, up)
    n_h = len(hidden)
    assert got[:n_h].mean() > 0.95  # the underside and the interior
    assert not got[n_h:].any()  # not the ground, the trunk, the bench, the bird
    assert not support_members(core, cand, up)[:n_h].any()  # the lowest point's column misses it all
    # y up (a capture's frame): the same answer but where the footprint's cells fall otherwise
    swap = [0, 2, 1]
    got_y = under_members(core[:, swap], cand[:, swap], np.array([0.0, 1.0, 0.0]))
    assert (got_y == got).mean() > 0.995 and not got_y[n_h:].any()
    assert not under_members(core, bird, up).any()
    # beside the canopy, in a square of its footprint box that the core does not occupy: not under it
    corner = np.array([[3.9, 3.9, 6.2]])  # inside the dome's bounding box, outside its round footprint
    assert not under_members(core, corner, up).any()


def test_completion_under_adds_only_what_no_view_showed():
    """complete_instance with support="under": the views saw a dome (radius 3 at 5 m) and one branch hanging
    from its +x rim down to 3 m (the core); under them hang the canopy's hidden lower bowl and, on the -x
    side, a seen piece of something else (it won pixels, inside the masks as much as out). The convex hull
    of the core leaves most of the bowl out; "under" adds the bowl's part above the core's lowest point, and
    not the seen piece: what a view showed is the masks' call."""
    from qg_dist.query.complete import complete_instance
    from qg_dist.query.lift import Votes

    rng = np.random.default_rng(5)
    d = rng.normal(size=(8000, 3))
    d[:, 2] = np.abs(d[:, 2])
    dome = 3.0 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.0, 0.0, 5.0]
    branch = np.column_stack([rng.uniform(2.6, 3.0, 400), rng.uniform(-0.2, 0.2, 400), rng.uniform(3.0, 5.0, 400)])
    d = rng.normal(size=(6000, 3))
    d[:, 2] = -np.abs(d[:, 2])
    bowl = 2.95 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.0, 0.0, 5.0]
    other = np.column_stack([rng.uniform(-2.0, -1.0, 300), rng.uniform(-0.3, 0.3, 300), rng.uniform(3.5, 4.2, 300)])
    pos = np.concatenate([dome, branch, bowl, other])
    core = np.arange(len(dome) + len(branch))
    bowl_ids = np.arange(len(core), len(core) + len(bowl))
    other_ids = np.arange(len(pos) - len(other), len(pos))
    seen = np.concatenate([core, other_ids])  # the views showed the core and the other piece
    votes = Votes(seen, np.where(seen < len(core), 5, 1), np.where(seen < len(core), 0.0, 1.0))
    up = np.array([0.0, 0.0, 1.0])
    plain = complete_instance(pos, core, votes, hull="convex")
    got = complete_instance(pos, core, votes, hull="convex", support_up=up, support="under")
    reachable = bowl_ids[pos[bowl_ids, 2] > 3.05]  # above the core's lowest point
    assert np.isin(reachable, plain).mean() < 0.6
    assert np.isin(reachable, got).mean() > 0.95
    assert not np.isin(other_ids, got).any() and not np.isin(other_ids, plain).any()
    assert not np.isin(bowl_ids[pos[bowl_ids, 2] < 2.95], got).any()  # below the whole core: not under it


def _box_building(rng, n_ground: int):
    """(ground [n_ground, 3] over 40 x 40 m with 0.02 m of noise, four walls 0.1..6 m of an 8 x 6 m box
    building, its roof at 6.1 m)."""
    ground = np.column_stack([rng.uniform(-20, 20, n_ground), rng.uniform(-20, 20, n_ground),
                              rng.normal(0, 0.02, n_ground)])
    t = rng.uniform(0, 1, (4, 2000))
    h = rng.uniform(0.1, 6.0, (4, 2000))
    walls = np.concatenate([np.column_stack([-4 + 8 * t[0], np.full(2000, -3.0), h[0]]),
                            np.column_stack([-4 + 8 * t[1], np.full(2000, 3.0), h[1]]),
                            np.column_stack([np.full(2000, -4.0), -3 + 6 * t[2], h[2]]),
                            np.column_stack([np.full(2000, 4.0), -3 + 6 * t[3], h[3]])])
    roof = np.column_stack([rng.uniform(-4, 4, 3000), rng.uniform(-3, 3, 3000), np.full(3000, 6.1)])
    return ground, walls, roof


def test_support_completion_takes_the_column_under_a_roof_down_to_the_ground():
    """A box building (walls 0..6 m) on a ground plane, seen from above: only its roof is lifted. The
    column under the roof down to the ground layer is its walls; the ground, the neighbour beside it and
    anything above the roof stay out; a roof with nothing under it gets nothing."""
    from qg_dist.query.complete import support_members

    rng = np.random.default_rng(2)
    ground, walls, roof = _box_building(rng, 40000)
    neighbour = np.column_stack([rng.uniform(6, 9, 500), rng.uniform(-3, 3, 500), rng.uniform(0.1, 5, 500)])
    bird = np.array([[0.0, 0.0, 9.0]])
    cand = np.concatenate([ground, walls, neighbour, bird])
    got = support_members(roof, cand, np.array([0.0, 0.0, 1.0]), margin=0.15)
    n_g, n_w = len(ground), len(walls)
    assert got[n_g:n_g + n_w].mean() > 0.95  # the walls
    assert got[:n_g].mean() < 0.01 and not got[n_g + n_w:].any()  # not the ground, the neighbour, the bird
    # the same scene with y up (a capture's frame): the same answer
    swap = [0, 2, 1]
    got_y = support_members(roof[:, swap], cand[:, swap], np.array([0.0, 1.0, 0.0]), margin=0.15)
    assert np.array_equal(got, got_y)
    assert not support_members(roof, bird, np.array([0.0, 0.0, 1.0])).any()  # nothing under it


def test_the_box_of_a_facade_seen_down_to_its_foot_keeps_no_ground_with_the_ground_cut():
    """A box building on a ground plane, seen from one side and above: the roof and the front wall down to
    0.15 m are lifted. The box around them (completion's few-view hull) reaches the ground layer; with the
    ground cut it keeps the building (the back walls from the column) and none of the ground, inside the
    walls or in front of them. Without it, the ground in the box comes too."""
    from qg_dist.query.complete import complete_instance, support_column
    from qg_dist.query.lift import Votes

    rng = np.random.default_rng(3)
    ground, walls, roof = _box_building(rng, 60000)
    pts = np.concatenate([ground, walls, roof]).astype(np.float32)
    n_g, n_w = len(ground), len(walls)
    building = np.arange(n_g, len(pts))
    front = n_g + np.flatnonzero(walls[:2000, 2] > 0.15)  # the front wall (y = -3) above 0.15 m
    core = np.sort(np.concatenate([front, np.arange(n_g + n_w, len(pts))]))
    no_votes = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    up = np.array([0.0, 0.0, 1.0])
    _, ground_h = support_column(pts[core].astype(np.float64), pts[:n_g].astype(np.float64), up, margin=0.15)
    assert ground_h is not None and 0.0 < ground_h < 0.15  # the top of the ground layer's densest bin
    cut = complete_instance(pts, core, no_votes, hull="box", support_up=up, ground_cut=True)
    kept = complete_instance(pts, core, no_votes, hull="box", support_up=up, ground_cut=False)
    assert np.isin(building, cut).mean() > 0.95  # the walls the view did not show came from the box and column
    assert np.isin(cut, np.arange(n_g)).sum() < 0.005 * len(cut)  # next to no ground
    assert np.isin(kept, np.arange(n_g)).sum() > 0.05 * len(kept)  # without the cut: the ground in the box


def _lamp_over_a_van(rng):
    """A street lamp (a 1.8 m head 6.3-6.6 m up, its pole standing half outside the head's footprint at one
    end), a van parked under the other end of the head, and the ground: (points, the lamp's, the van's, the
    ground's index ranges, the seen top of the head)."""
    ground = np.column_stack([rng.uniform(-3, 3, 20000), rng.uniform(-3, 3, 20000), rng.uniform(0, 0.05, 20000)])
    a, z = rng.uniform(0, 2 * np.pi, 3000), rng.uniform(0.05, 6.3, 3000)
    pole = np.column_stack([0.08 * np.cos(a), 0.9 + 0.08 * np.sin(a), z])
    head = np.column_stack([rng.uniform(-0.15, 0.15, 4000), rng.uniform(-0.9, 0.9, 4000), rng.uniform(6.3, 6.6, 4000)])
    u = rng.uniform(0, 1, (3, 4000))
    van = np.column_stack([-1 + 2 * u[0], -1.5 + 2 * u[1], 0.3 + 1.7 * u[2]])
    side = rng.integers(0, 3, 4000)  # points on the van's shell: snap one coordinate to a face
    van[side == 0, 0] = np.where(rng.random((side == 0).sum()) < 0.5, -1.0, 1.0)
    van[side == 1, 1] = np.where(rng.random((side == 1).sum()) < 0.5, -1.5, 0.5)
    van[side == 2, 2] = 2.0
    pts = np.concatenate([ground, pole, head, van])
    n_g, n_p, n_h = len(ground), len(pole), len(head)
    lamp = np.arange(n_g, n_g + n_p + n_h)
    vans = np.arange(n_g + n_p + n_h, len(pts))
    top = n_g + n_p + np.flatnonzero(head[:, 2] > 6.5)
    return pts, lamp, vans, np.arange(n_g), top


def test_the_column_is_searched_deeper_until_it_reaches_what_stands_on_the_ground():
    """The head's extent (1.83 m) times 3 stops 0.9 m above the ground: the deep column goes on to it."""
    from qg_dist.query.complete import deep_column
    from qg_dist.query.positions import as_positions

    pts, lamp, vans, ground, top = _lamp_over_a_van(np.random.default_rng(4))
    up = np.array([0.0, 0.0, 1.0])
    core = pts[top]
    col0, pos0, _, _, k0 = deep_column(as_positions(pts), core, up, margin=0.04, doublings=0)
    col3, pos3, _, top, k3 = deep_column(as_positions(pts), core, up, margin=0.04, doublings=3)
    assert pos0[:, 2].min() > 0.5 and not np.isin(ground, col0).any() and k0 == 0
    assert pos3[:, 2].min() < 0.05 and np.isin(ground, col3).any() and k3 == 1
    assert top < 2.1  # a column searched deeper ends on its lowest dense layer (the van's roof or the ground)


def test_the_ground_is_the_densest_of_the_columns_lowest_bins():
    """Under the seen top of the head, the rest of the head is the densest layer: 'densest' ends the column
    there, 'lowest' on the ground (or the van's roof: both lie in its lowest quarter)."""
    from qg_dist.query.complete import support_column

    pts, lamp, vans, ground, top = _lamp_over_a_van(np.random.default_rng(5))
    up = np.array([0.0, 0.0, 1.0])
    _, densest = support_column(pts[top], pts, up, margin=0.04, bins=128, ground="densest")
    _, lowest = support_column(pts[top], pts, up, margin=0.04, bins=128, ground="lowest")
    assert densest > 6.2 and lowest < 2.1
    with pytest.raises(ValueError, match="unknown ground"):
        support_column(pts[top], pts, up, ground="highest")


def test_connected_to_keeps_what_hangs_from_the_core_not_what_stands_apart():
    from qg_dist.query.complete import connected_to

    rng = np.random.default_rng(6)
    core = np.column_stack([rng.uniform(0, 1, 500), rng.uniform(0, 0.2, 500), rng.uniform(5, 5.2, 500)])
    stem = np.column_stack([rng.uniform(0, 0.1, 800), rng.uniform(0, 0.1, 800), rng.uniform(0, 5, 800)])
    apart = np.column_stack([rng.uniform(2, 3, 500), rng.uniform(0, 0.2, 500), rng.uniform(0, 1, 500)])
    got = connected_to(core, np.concatenate([stem, apart]))
    assert got[:800].all() and not got[800:].any()
    assert not connected_to(core, np.zeros((0, 3))).any() and not connected_to(np.zeros((0, 3)), stem).any()


def test_a_lamp_seen_from_above_gets_its_pole_not_the_van_under_its_arm():
    """One aerial view lifts the top of a lamp's head. The deep column (searched to the ground, ending on
    its lowest dense layer, keeping what joins the head, its footprint widened by half its narrower side)
    restores the pole down to the ground and keeps the van under the head's other end out; the van's roof,
    seen outside the mask, contradicts. The column of 3 extents ending on its densest bin kept next to
    none of the pole."""
    pts, lamp, vans, ground, top = _lamp_over_a_van(np.random.default_rng(7))
    pts = pts.astype(np.float32)
    roof = vans[pts[vans, 2] > 1.99]
    votes = Votes(roof, np.zeros(len(roof), np.int64), np.full(len(roof), 5.0))
    up = np.array([0.0, 0.0, 1.0])
    new = complete_instance(pts, top, votes, hull="box", support_up=up, ground_cut=True, column_doublings=3)
    old = complete_instance(pts, top, votes, hull="box", support_up=up, ground_cut=True)
    assert np.isin(lamp, new).mean() > 0.9
    assert np.isin(vans, new).sum() < 0.01 * len(vans) and np.isin(ground, new).sum() < 0.01 * len(ground)
    assert np.isin(lamp, old).mean() < 0.5
    sparse = complete_instance(pts, top[::20], votes, hull="box", support_up=up, ground_cut=True, column_doublings=3)
    assert np.isin(lamp, sparse).mean() > 0.9 and np.isin(vans, sparse).sum() < 0.01 * len(vans)  # 67 seen


def test_a_column_that_reaches_its_ground_in_3_extents_is_as_before():
    """Under a roof the column reaches the ground within 3 extents: with doublings allowed, completion
    gives exactly what it gave without (no deeper search, no widening, no connection)."""
    rng = np.random.default_rng(8)
    ground, walls, roof = _box_building(rng, 40000)
    pts = np.concatenate([ground, walls, roof]).astype(np.float32)
    core = np.arange(len(ground) + len(walls), len(pts))
    no_votes = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    up = np.array([0.0, 0.0, 1.0])
    for cut in (False, True):
        a = complete_instance(pts, core, no_votes, hull="box", support_up=up, ground_cut=cut, column_doublings=0)
        b = complete_instance(pts, core, no_votes, hull="box", support_up=up, ground_cut=cut, column_doublings=3)
        assert np.array_equal(a, b)


def test_a_stray_gaussian_below_the_street_does_not_send_the_column_deeper():
    """A car on a street, one floater 11 m under it (3DGS scenes have them): the column is not searched
    deeper, so its ground stays the street's top and none of the street under the car comes in."""
    from qg_dist.query.complete import deep_column
    from qg_dist.query.positions import as_positions

    rng = np.random.default_rng(9)
    street = np.column_stack([rng.uniform(-10, 10, 100000), rng.uniform(-10, 10, 100000), rng.uniform(0, 0.05, 100000)])
    u = rng.uniform(0, 1, (3, 10000))
    car = np.column_stack([-2.25 + 4.5 * u[0], -0.9 + 1.8 * u[1], 0.03 + 1.47 * u[2]])
    side = rng.integers(0, 3, 10000)
    car[side == 0, 0] = np.where(rng.random((side == 0).sum()) < 0.5, -2.25, 2.25)
    car[side == 1, 1] = np.where(rng.random((side == 1).sum()) < 0.5, -0.9, 0.9)
    car[side == 2, 2] = 1.5
    pts = np.concatenate([street, car, [[0.3, 0.1, -11.0]]]).astype(np.float32)
    top = len(street) + np.flatnonzero(car[:, 2] > 1.49)
    up = np.array([0.0, 0.0, 1.0])
    *_, ground, k = deep_column(as_positions(pts), pts[top].astype(np.float64), up, margin=0.09, doublings=3,
                                widen=0.5)
    assert k == 0 and ground > 0.0
    no_votes = Votes(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    got = complete_instance(pts, top, no_votes, hull="box", support_up=up, ground_cut=True, column_doublings=3)
    assert np.isin(np.arange(len(street)), got).sum() == 0


def test_connected_to_merges_crowded_cells_and_keeps_every_chain():
    """A clump of 20,000 points under a sparse head, beside a sparse stem and a sparse block apart: eps is the
    sparse spacing, so the clump crowds its cells. The crowded path (cubes of eps/4 diagonal linked within
    1.5 eps) gives the exact single-link answer here."""
    from qg_dist.query.complete import connected_to

    rng = np.random.default_rng(10)
    core = np.column_stack([rng.uniform(0, 1, 300), rng.uniform(0, 0.2, 300), rng.uniform(5, 5.2, 300)])
    clump = rng.uniform(0, 0.1, (20000, 3)) + [0.0, 0.0, 4.9]
    stem = np.column_stack([rng.uniform(0, 0.1, 4000), rng.uniform(0, 0.1, 4000), rng.uniform(0, 5, 4000)])
    apart = np.column_stack([rng.uniform(2, 3, 2000), rng.uniform(0, 0.2, 2000), rng.uniform(0, 1, 2000)])
    pts = np.concatenate([clump, stem, apart])
    exact = connected_to(core, pts, crowded=10 ** 9)
    merged = connected_to(core, pts, crowded=256)
    assert np.array_equal(exact, merged)
    assert merged[:24000].all() and not merged[24000:].any()
