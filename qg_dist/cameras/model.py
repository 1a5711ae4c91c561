"""Pinhole camera in the conventions of the reference 3DGS rasterizer.

World-to-camera: ``x_cam = R @ x_world + t``; OpenCV axes (x right, y down, z forward); pixel (i, j) has
its centre at (i + 0.5, j + 0.5); the principal point defaults to (W/2, H/2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    name: str  # img_name: output files are <name>.png / <name>.npz
    width: int
    height: int
    fx: float
    fy: float
    R: np.ndarray  # [3, 3] float64 world-to-camera rotation
    t: np.ndarray  # [3] float64 world-to-camera translation
    cx: float | None = None  # principal point, pixels; None -> width / 2
    cy: float | None = None  # None -> height / 2
    id: int = 0

    @property
    def ppx(self) -> float:
        return self.width / 2.0 if self.cx is None else float(self.cx)

    @property
    def ppy(self) -> float:
        return self.height / 2.0 if self.cy is None else float(self.cy)

    @property
    def tan_fovx(self) -> float:  # tan(fov_x / 2)
        return self.width / (2.0 * self.fx)

    @property
    def tan_fovy(self) -> float:
        return self.height / (2.0 * self.fy)

    @property
    def center(self) -> np.ndarray:  # [3] camera centre in world space
        return -np.asarray(self.R, np.float64).T @ np.asarray(self.t, np.float64)

    def depth(self, points) -> np.ndarray:  # [n] camera-space z of world points [n, 3], float64
        return np.asarray(points, np.float64) @ np.asarray(self.R, np.float64)[2] + float(
            np.ravel(np.asarray(self.t, np.float64))[2])

    @property
    def viewmat(self) -> np.ndarray:  # [4, 4] world-to-camera
        m = np.eye(4)
        m[:3, :3] = self.R
        m[:3, 3] = self.t
        return m

    def scaled(self, factor: float) -> "Camera":
        """Same camera at ``factor`` times the resolution (intrinsics scaled with it)."""
        w, h = max(1, int(round(self.width * factor))), max(1, int(round(self.height * factor)))
        sx, sy = w / self.width, h / self.height
        return Camera(
            self.name, w, h, self.fx * sx, self.fy * sy, self.R, self.t,
            None if self.cx is None else self.cx * sx, None if self.cy is None else self.cy * sy, self.id,
        )

    @staticmethod
    def look_at(name: str, eye, target, *, width: int, height: int, fov_x_deg: float = 60.0,
                up=(0.0, 0.0, 1.0), id: int = 0) -> "Camera":
        """Camera at ``eye`` looking at ``target`` with world ``up`` (z-up by default) kept up in the image."""
        eye = np.asarray(eye, np.float64)
        fwd = np.asarray(target, np.float64) - eye
        fwd /= np.linalg.norm(fwd)
        up = np.asarray(up, np.float64)
        right = np.cross(fwd, up)
        if np.linalg.norm(right) < 1e-9:  # looking straight along up: pick any right vector
            right = np.cross(fwd, [0.0, 1.0, 0.0] if abs(fwd[1]) < 0.9 else [1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        R = np.stack([right, down, fwd])  # rows: camera axes in world coordinates
        fx = width / (2.0 * np.tan(np.radians(fov_x_deg) / 2.0))
        return Camera(name, width, height, fx, fx, R, -R @ eye, id=id)
