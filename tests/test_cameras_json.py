"""Inria cameras.json: round trip, conventions, and clear errors for bad files."""

import json

import numpy as np
import pytest

from qg_dist.cameras.inria_json import read_cameras_json, write_cameras_json
from qg_dist.cameras.model import Camera
from qg_dist.errors import QGInputError


def _cams():
    return [Camera.look_at(f"v{k:03d}", eye=(10 * np.cos(k), 10 * np.sin(k), 3.0 + k), target=(0, 0, 0),
                           width=64 + k, height=48, id=k) for k in range(5)]


def test_round_trip_keeps_extrinsics_and_intrinsics(tmp_path):
    cams = _cams()
    write_cameras_json(tmp_path / "cameras.json", cams)
    back = read_cameras_json(tmp_path / "cameras.json")
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        np.testing.assert_allclose(a.R, b.R, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        assert (a.width, a.height, a.fx, a.fy, a.id) == (b.width, b.height, b.fx, b.fy, b.id)


def test_inria_convention_rotation_is_camera_to_world(tmp_path):
    # camera at (0, 0, -5) looking down +z with identity camera-to-world rotation
    entry = {"id": 0, "img_name": "a", "width": 10, "height": 8, "position": [0, 0, -5],
             "rotation": np.eye(3).tolist(), "fx": 5.0, "fy": 6.0}
    (tmp_path / "c.json").write_text(json.dumps([entry]))
    cam = read_cameras_json(tmp_path / "c.json")[0]
    np.testing.assert_allclose(cam.R @ np.zeros(3) + cam.t, [0, 0, 5])  # origin is 5 m in front
    np.testing.assert_allclose(cam.center, [0, 0, -5])
    assert cam.ppx == 5.0 and cam.ppy == 4.0


def test_look_at_points_z_forward_and_keeps_up_up():
    cam = Camera.look_at("a", eye=(0, -10, 0), target=(0, 0, 0), width=100, height=100)
    p = cam.R @ np.array([0.0, 0.0, 0.0]) + cam.t
    assert p[2] == pytest.approx(10.0) and abs(p[0]) < 1e-9 and abs(p[1]) < 1e-9
    above = cam.R @ np.array([0.0, 0.0, 1.0]) + cam.t
    assert above[1] < 0  # world up is image up (y down)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda e: e.pop("fx"), "missing field(s) fx"),
        (lambda e: e.update(rotation=[[1, 0, 0], [0, 2, 0], [0, 0, 1]]), "not orthonormal"),
        (lambda e: e.update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "not orthonormal"),
        (lambda e: e.update(position=[0, float("nan"), 0]), "NaN"),
        (lambda e: e.update(width=0), "must be positive"),
        (lambda e: e.update(rotation=[1, 2, 3]), "3x3"),
    ],
)
def test_bad_camera_entries_name_file_and_problem(tmp_path, mutate, message):
    entry = {"id": 0, "img_name": "a", "width": 10, "height": 8, "position": [0, 0, -5],
             "rotation": np.eye(3).tolist(), "fx": 5.0, "fy": 5.0}
    mutate(entry)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps([entry]))
    with pytest.raises(QGInputError) as err:
        read_cameras_json(path)
    assert str(path) in str(err.value) and message in str(err.value)


@pytest.mark.parametrize("text, message", [("{not json", "not valid JSON"), ("[]", "non-empty JSON list"),
                                           ('{"a": 1}', "non-empty JSON list")])
def test_bad_camera_files(tmp_path, text, message):
    path = tmp_path / "cams.json"
    path.write_text(text)
    with pytest.raises(QGInputError, match=message):
        read_cameras_json(path)


def test_missing_camera_file(tmp_path):
    with pytest.raises(QGInputError, match="no such file"):
        read_cameras_json(tmp_path / "nope.json")
