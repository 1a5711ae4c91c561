"""Inria ``cameras.json``: a list of {id, img_name, width, height, position, rotation, fx, fy}.

``rotation`` is the camera-to-world 3x3 (rows), ``position`` the camera centre, so
R_w2c = rotation^T and t = -rotation^T @ position.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from qg_dist.cameras.model import Camera
from qg_dist.errors import QGInputError
from qg_dist.util.atomic import atomic_write_text

_REQUIRED = ("img_name", "width", "height", "position", "rotation", "fx", "fy")


def _camera_from_entry(path: str, k: int, e) -> Camera:
    if not isinstance(e, dict):
        raise QGInputError(path, f"camera {k} is not an object")
    missing = [f for f in _REQUIRED if f not in e]
    if missing:
        raise QGInputError(path, f"camera {k} ({e.get('img_name', '?')}) is missing field(s) {', '.join(missing)}")
    try:
        rot = np.asarray(e["rotation"], np.float64)
        pos = np.asarray(e["position"], np.float64)
        w, h = int(e["width"]), int(e["height"])
        fx, fy = float(e["fx"]), float(e["fy"])
    except (TypeError, ValueError) as exc:
        raise QGInputError(path, f"camera {k} has a malformed field: {exc}") from None
    name = str(e["img_name"])
    if rot.shape != (3, 3) or pos.shape != (3,):
        raise QGInputError(path, f"camera {k} ({name}): rotation must be 3x3 and position 3 numbers")
    if not (np.isfinite(rot).all() and np.isfinite(pos).all() and math.isfinite(fx) and math.isfinite(fy)):
        raise QGInputError(path, f"camera {k} ({name}) has NaN or infinite values")
    if w <= 0 or h <= 0 or fx <= 0 or fy <= 0:
        raise QGInputError(path, f"camera {k} ({name}): width, height, fx, fy must be positive")
    err = np.abs(rot @ rot.T - np.eye(3)).max()
    if err > 1e-3 or np.linalg.det(rot) < 0:
        raise QGInputError(path, f"camera {k} ({name}): rotation is not orthonormal (|R R^T - I| = {err:.3g}, "
                                 f"det = {np.linalg.det(rot):.3g})")
    R = rot.T
    cx = float(e["cx"]) if "cx" in e else None
    cy = float(e["cy"]) if "cy" in e else None
    return Camera(name, w, h, fx, fy, R, -R @ pos, cx, cy, int(e.get("id", k)))


def read_cameras_json(path: str | os.PathLike) -> list[Camera]:
    path = os.fspath(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise QGInputError(path, "no such file") from None
    except OSError as exc:
        raise QGInputError(path, f"cannot read: {exc.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise QGInputError(path, f"not valid JSON (line {exc.lineno}: {exc.msg})") from None
    if not isinstance(data, list) or not data:
        raise QGInputError(path, "expected a non-empty JSON list of cameras")
    cams = [_camera_from_entry(path, k, e) for k, e in enumerate(data)]
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise QGInputError(path, "img_name values are not unique")
    return cams


def camera_to_entry(cam: Camera) -> dict:
    R = np.asarray(cam.R, np.float64)
    e = {
        "id": int(cam.id),
        "img_name": cam.name,
        "width": int(cam.width),
        "height": int(cam.height),
        "position": cam.center.tolist(),
        "rotation": R.T.tolist(),
        "fx": float(cam.fx),
        "fy": float(cam.fy),
    }
    if cam.cx is not None:
        e["cx"] = float(cam.cx)
    if cam.cy is not None:
        e["cy"] = float(cam.cy)
    return e


def write_cameras_json(path: str | os.PathLike, cams: list[Camera]) -> None:
    atomic_write_text(path, json.dumps([camera_to_entry(c) for c in cams], indent=1))
