"""The up direction: from cameras (level, pitched, all facing one way), from a scene's points (the real
scenes, the synthetic city under every axis rotation), the config override; orbits that frame the box."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from qg_dist.cameras.generate import orbit_cameras
from qg_dist.cameras.model import Camera
from qg_dist.cameras.up import AXES, up_from_cameras, up_from_points, world_up
from real_data import REAL


@pytest.mark.parametrize("up", [(0, 0, 1), (0, -1, 0), (1, 2, -3)])
def test_up_from_pitched_orbit_cameras(up):
    up = np.asarray(up, float) / np.linalg.norm(up)
    cams = orbit_cameras([-1, -1, -1], [1, 1, 1], 9, width=64, height=48, elevation_deg=40, up=up)
    assert np.allclose(up_from_cameras(cams), up, atol=1e-9)  # pitch down does not tilt it


def test_up_from_cameras_facing_one_way():
    cams = [Camera.look_at(f"c{k}", [k, -5, 1.5], [k, 0, 0.5], width=32, height=32) for k in range(4)]
    got = up_from_cameras(cams)
    assert np.isclose(np.linalg.norm(got), 1) and got[2] > 0.95  # z up, as look_at held them
    with pytest.raises(ValueError):
        up_from_cameras([])


def _rotations():
    """The 24 proper rotations that map coordinate axes onto coordinate axes."""
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            R = np.zeros((3, 3))
            for i, (p, s) in enumerate(zip(perm, signs)):
                R[i, p] = s
            if np.isclose(np.linalg.det(R), 1):
                yield R


def test_up_from_points_follows_the_synthetic_city_through_every_axis_rotation(city_small):
    from qg_dist.scene.io import load_scene

    p = load_scene(city_small / "scene.ply").positions.astype(np.float64)[::3]
    rots = list(_rotations())
    assert len(rots) == 24
    for R in rots:
        assert np.array_equal(up_from_points(p @ R.T), R @ [0.0, 0.0, 1.0])


@pytest.mark.parametrize("name, up", [("guitar.compressed.ply", (0, -1, 0)), ("biker.compressed.ply", (0, -1, 0)),
                                      ("donut.ply", (0, 0, 1))])
def test_up_from_points_on_the_real_scenes(name, up):
    from qg_dist.scene.io import load_scene

    path = REAL / name
    if not path.is_file():
        pytest.skip(f"{path} not found")
    assert np.array_equal(up_from_points(load_scene(path).positions), up)


def test_world_up_precedence():
    cams = orbit_cameras([-1, -1, -1], [1, 1, 1], 6, width=32, height=32, up=(0, -1, 0))
    pts = np.random.default_rng(0).normal(size=(500, 3))
    assert world_up((0, 0, 2), cams=cams, points=pts)[1] == "config"
    assert np.allclose(world_up((0, 0, 2), cams=cams)[0], [0, 0, 1])
    up, how = world_up((0, 0, 0), cams=cams, points=pts)
    assert how == "cameras" and np.allclose(up, [0, -1, 0])
    assert world_up((0, 0, 0), points=pts)[1] == "scene"
    assert len(AXES) == 6
    with pytest.raises(ValueError):
        world_up((0, 0, 0))


def test_box_fit_orbits_frame_the_box_and_fill_it():
    lo, hi = np.array([-0.5, -4.0, -0.4]), np.array([0.6, 0.0, 0.8])  # a tall thing, y down
    fills = {}
    for fit in ("sphere", "box"):
        cams = orbit_cameras(lo, hi, 8, width=200, height=150, elevation_deg=20, up=(0, -1, 0), fit=fit)
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        fill = []
        for c in cams:
            p = corners @ c.R.T + c.t
            u, v = c.fx * p[:, 0] / p[:, 2] + c.ppx, c.fy * p[:, 1] / p[:, 2] + c.ppy
            assert (p[:, 2] > 0).all() and (u >= 0).all() and (u <= 200).all() and (v >= 0).all() and (v <= 150).all()
            fill.append(max((u.max() - u.min()) / 200, (v.max() - v.min()) / 150))
        fills[fit] = min(fill)
    assert fills["box"] > 0.83 and fills["box"] > fills["sphere"] + 0.03  # the box spans the frame (8% margin)
    with pytest.raises(ValueError):
        orbit_cameras(lo, hi, 2, width=8, height=8, fit="tight")


def test_generated_views_of_the_guitar_stand_upright():
    """Generated views (views.up = [0, 0, 0]: estimated) keep the guitar's headstock at the top of the image."""
    from qg_dist.cli.common import load_views
    from qg_dist.config import Config
    from qg_dist.sources import open_source

    path = REAL / "guitar.compressed.ply"
    if not path.is_file():
        pytest.skip(f"{path} not found")
    src = open_source(path)
    cams = load_views(None, src, Config().views)
    top = src.positions.array[np.argmin(src.positions.array[:, 1])]  # y down: the headstock's tip
    for c in cams[::6]:
        assert -c.R[1] @ [0, -1, 0] > math.cos(math.radians(45))  # image up is world up (-y)
        p = c.R @ top + c.t
        assert c.fy * p[1] / p[2] + c.ppy < c.height / 3  # the headstock is in the top third
