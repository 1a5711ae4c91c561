"""Generated views: orbit, oblique aerial grid, street level; generic up vectors; Inria JSON round trip."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qg_dist.cameras.generate import aerial_grid_cameras, orbit_cameras, street_cameras, up_frame
from qg_dist.cameras.inria_json import read_cameras_json, write_cameras_json

LO, HI = np.array([-2.0, -1.0, 0.0]), np.array([4.0, 3.0, 2.0])


def _project(cam, pts):
    p = pts @ np.asarray(cam.R).T + cam.t
    return np.stack([cam.fx * p[:, 0] / p[:, 2] + cam.ppx, cam.fy * p[:, 1] / p[:, 2] + cam.ppy], 1), p[:, 2]


def _corners(lo, hi):
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _forward(cam):
    return np.asarray(cam.R)[2]


def test_up_frame():
    assert np.allclose(up_frame(), np.eye(3))
    for up in ((0, -1, 0), (1, 2, 3), (1, 0, 0)):
        F = up_frame(up)
        assert np.allclose(F @ F.T, np.eye(3)) and np.isclose(np.linalg.det(F), 1.0)
        assert np.allclose(F[2], np.asarray(up) / np.linalg.norm(up))


@pytest.mark.parametrize("up", [(0, 0, 1), (0, -1, 0)])
def test_orbit_sees_the_whole_box_from_every_side(up):
    cams = orbit_cameras(LO, HI, 12, width=320, height=240, elevation_deg=30, up=up)
    assert len(cams) == 12 and len({c.name for c in cams}) == 12
    centre = (LO + HI) / 2
    upn = np.asarray(up, float) / np.linalg.norm(up)
    for c in cams:
        uv, z = _project(c, centre[None])
        assert np.allclose(uv[0], [160, 120], atol=1e-6)  # looks at the centre
        uv, z = _project(c, _corners(LO, HI))
        assert (z > 0).all() and (uv >= 0).all() and (uv[:, 0] <= 320).all() and (uv[:, 1] <= 240).all()
        d = c.center - centre
        assert math.isclose(math.degrees(math.asin(d @ upn / np.linalg.norm(d))), 30.0, abs_tol=1e-6)
        # image "up" (-y camera axis) points along world up
        assert -np.asarray(c.R)[1] @ upn > 0.5
    F = up_frame(up)
    az = [math.atan2(*(F @ (c.center - centre))[:2][::-1]) for c in cams]
    assert np.allclose(np.diff(np.unwrap(az)), 2 * math.pi / 12)


def test_aerial_grid_geometry():
    cams = aerial_grid_cameras(LO, HI, nx=3, ny=2, width=400, height=300, altitude=10.0, pitch_deg=45.0, headings=4)
    assert len(cams) == 3 * 2 * 4
    for c in cams:
        assert math.isclose(c.center[2], LO[2] + 10.0)
        f = _forward(c)
        assert math.isclose(math.degrees(math.asin(-f[2])), 45.0, abs_tol=1e-6)
    # the first camera looks at the first cell centre on the ground
    uv, _ = _project(cams[0], np.array([[LO[0] + 1.0, LO[1] + 1.0, LO[2]]]))
    assert np.allclose(uv[0], [200, 150], atol=1e-6)
    nadir = aerial_grid_cameras(LO, HI, nx=1, ny=1, width=64, height=64, altitude=5.0, pitch_deg=90.0, headings=1)
    assert np.allclose(_forward(nadir[0]), [0, 0, -1], atol=1e-3)
    with pytest.raises(ValueError):
        aerial_grid_cameras(LO, HI, nx=0, ny=1, width=64, height=64, altitude=5.0)


def test_street_views_along_paths_and_ring():
    path = np.array([[0.0, 0.0, 0.0], [10.0, 0.0, 0.0], [10.0, 10.0, 0.0]])
    cams = street_cameras(LO, HI, width=320, height=200, paths=[path], spacing=5.0, eye_height=1.7, look_down_deg=5)
    assert len(cams) == 2 * 4  # 4 positions along 20 m, forward and backward
    for c in cams:
        assert math.isclose(c.center[2], LO[2] + 1.7)
        f = _forward(c)
        assert math.isclose(math.degrees(math.asin(-f[2] / np.linalg.norm(f))), 5.0, abs_tol=0.01)
    assert np.allclose(_forward(cams[0])[:2] / np.linalg.norm(_forward(cams[0])[:2]), [1, 0])
    ring = street_cameras(LO, HI, 6, width=320, height=200)
    centre = (LO + HI) / 2
    for c in ring:
        to_c = centre[:2] - c.center[:2]
        f = _forward(c)[:2]
        assert f @ to_c / np.linalg.norm(f) / np.linalg.norm(to_c) > 0.99
    with pytest.raises(ValueError):
        street_cameras(LO, HI, width=320, height=200)


def test_generated_cameras_round_trip_inria_json(tmp_path):
    cams = orbit_cameras(LO, HI, 5, width=100, height=80) + aerial_grid_cameras(
        LO, HI, nx=1, ny=1, width=100, height=80, altitude=9.0)
    cams = [c.__class__(f"v{k}", c.width, c.height, c.fx, c.fy, c.R, c.t, id=k) for k, c in enumerate(cams)]
    write_cameras_json(tmp_path / "cameras.json", cams)
    back = read_cameras_json(tmp_path / "cameras.json")
    for a, b in zip(cams, back):
        assert a.name == b.name and np.allclose(a.R, b.R) and np.allclose(a.t, b.t) and a.fx == b.fx


def test_jitter_camera_is_a_small_move_without_roll():
    from qg_dist.cameras.generate import jitter_camera
    from qg_dist.cameras.model import Camera

    cam = Camera.look_at("a", (0.0, 0.0, 10.0), (30.0, 5.0, 0.0), width=320, height=200, fov_x_deg=70.0, id=3)
    j = jitter_camera(cam, right=1.0, lift=0.5, forward=-1.5, yaw_deg=3.0, pitch_deg=2.0, name="b")
    assert (j.name, j.id, j.width, j.height, j.fx, j.fy) == ("b", 3, 320, 200, cam.fx, cam.fy)
    R = np.asarray(j.R)
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert abs(R[0, 2]) < 1e-12  # image x axis horizontal: no roll
    f0 = np.asarray(cam.R)[2]
    h = f0.copy()
    h[2] = 0
    h /= np.linalg.norm(h)
    r = np.cross(h, [0, 0, 1])
    assert np.allclose(j.center - cam.center, r * 1.0 + h * -1.5 + [0, 0, 0.5])
    ang = math.degrees(math.acos(np.clip(R[2] @ f0, -1, 1)))
    assert 2.0 < ang < math.hypot(3.0, 2.0) + 0.5
    yaw = math.degrees(math.atan2(R[2, 1], R[2, 0]) - math.atan2(f0[1], f0[0]))
    assert np.isclose(yaw, -3.0, atol=1e-6)  # positive yaw turns right (clockwise seen from above)
    assert np.isclose(math.degrees(math.asin(-R[2, 2])) - math.degrees(math.asin(-f0[2])), -2.0, atol=1e-6)
    t = jitter_camera(cam, toward=(30.0, 20.0, 0.0), max_turn_deg=4.0)
    assert np.allclose(t.center, cam.center)
    assert np.isclose(math.degrees(math.acos(np.clip(np.asarray(t.R)[2] @ f0, -1, 1))), 4.0)
    again = jitter_camera(cam, right=1.0, lift=0.5, forward=-1.5, yaw_deg=3.0, pitch_deg=2.0, name="b")
    assert np.array_equal(again.R, j.R) and np.array_equal(again.t, j.t)
