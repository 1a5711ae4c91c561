"""Camera views generated from scene bounds: orbits, oblique aerial grids and street-level walks.

Generic: they need only an axis-aligned box (any scene, real or synthetic) and the world ``up`` direction
(z-up by default; many real captures are -y up). Heights and distances are measured along ``up`` inside a
frame (e1, e2, up) built from it, so a box in any orientation works.

All functions return ``Camera`` objects (OpenCV axes, world-to-camera, ``Camera.look_at``) named
``{name_prefix}_{k:04d}`` in generation order, with ``id`` = k. They are deterministic: same arguments, same
cameras.

Cost: O(number of cameras); no scene access.
"""

from __future__ import annotations

import math

import numpy as np

from qg_dist.cameras.model import Camera

__all__ = ["orbit_cameras", "aerial_grid_cameras", "street_cameras", "up_frame", "jitter_camera"]


def up_frame(up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """[3, 3] rows e1, e2, up: an orthonormal right-handed frame whose third axis is ``up``.
    For z-up this is the identity."""
    u = np.asarray(up, np.float64)
    n = np.linalg.norm(u)
    if not n > 0:
        raise ValueError("up must be a non-zero vector")
    u = u / n
    ref = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ u) * u
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2, u])


def _local_box(bounds_min, bounds_max, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.asarray(bounds_min, np.float64), np.asarray(bounds_max, np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or not np.all(hi >= lo):
        raise ValueError("bounds must be two 3-vectors with bounds_max >= bounds_min")
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    loc = corners @ F.T
    return loc.min(axis=0), loc.max(axis=0)


def _corners(lo, hi) -> np.ndarray:
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _check(width: int, height: int, fov_x_deg: float) -> None:
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError("width and height must be positive")
    if not 1.0 <= fov_x_deg <= 170.0:
        raise ValueError("fov_x_deg must be in [1, 170]")


def fit_distance(corners: np.ndarray, direction: np.ndarray, right: np.ndarray, down: np.ndarray, *,
                 tan_x: float, tan_y: float, margin: float = 0.05) -> float:
    """The smallest distance from the box centre (along -``direction``, the viewing direction) at which all
    ``corners`` [8, 3] (relative to the centre) project inside the frame shrunk by ``margin`` on each side.
    A corner o at camera depth D - o.d needs |o.r| <= (1 - margin) tan_x (D - o.d), the same for y."""
    d, r, u = corners @ direction, np.abs(corners @ right), np.abs(corners @ down)
    s = 1.0 - margin
    return float(max(1e-6, np.max(d + r / (s * tan_x)), np.max(d + u / (s * tan_y))))


def orbit_cameras(bounds_min, bounds_max, n: int, *, width: int, height: int, fov_x_deg: float = 60.0,
                  elevation_deg: float = 30.0, distance: float | None = None, start_azimuth_deg: float = 0.0,
                  up=(0.0, 0.0, 1.0), fit: str = "sphere", name_prefix: str = "orbit",
                  first_id: int = 0) -> list[Camera]:
    """``n`` cameras on a circle around the box centre, all looking at it.

    distance: from the centre; by default ``fit`` decides it: "sphere" fits the box's bounding sphere in
    the narrower field of view (10% margin; one distance for every camera), "box" brings each camera as
    close as its view of the box's 8 corners allows (8% margin: the box fills the frame from every side).
    elevation_deg: angle above the plane normal to ``up``.
    """
    _check(width, height, fov_x_deg)
    if n < 0:
        raise ValueError("n must be >= 0")
    if fit not in ("sphere", "box"):
        raise ValueError(f"fit must be 'sphere' or 'box', got {fit!r}")
    F = up_frame(up)
    lo, hi = _local_box(bounds_min, bounds_max, F)
    c_loc = 0.5 * (lo + hi)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    tan_x = math.tan(math.radians(fov_x_deg) / 2)
    if distance is None and fit == "sphere":
        half_min = math.atan(tan_x * min(1.0, height / width))
        distance = 1.1 * max(radius, 1e-6) / math.sin(half_min)
    corners = _corners(bounds_min, bounds_max) - c_loc @ F
    el = math.radians(elevation_deg)
    cams = []
    for k in range(n):
        az = math.radians(start_azimuth_deg) + 2 * math.pi * k / max(n, 1)
        unit = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        dist = distance
        if dist is None:  # fit == "box": the camera axes of Camera.look_at for this direction
            fwd = -(unit @ F)
            right = np.cross(fwd, F[2])
            if np.linalg.norm(right) < 1e-9:  # looking straight down: as Camera.look_at picks it
                right = np.cross(fwd, [0.0, 1.0, 0.0] if abs(fwd[1]) < 0.9 else [1.0, 0.0, 0.0])
            right /= np.linalg.norm(right)
            dist = fit_distance(corners, fwd, right, np.cross(fwd, right), tan_x=tan_x,
                                tan_y=tan_x * height / width, margin=0.08)
        off = unit * dist
        eye = (c_loc + off) @ F
        cams.append(Camera.look_at(f"{name_prefix}_{k:04d}", eye, c_loc @ F, width=width, height=height,
                                   fov_x_deg=fov_x_deg, up=F[2], id=first_id + k))
    return cams


def aerial_grid_cameras(bounds_min, bounds_max, *, nx: int, ny: int, width: int, height: int,
                        altitude: float, pitch_deg: float = 45.0, headings: int = 4,
                        heading_offset_deg: float = 45.0, fov_x_deg: float = 60.0, up=(0.0, 0.0, 1.0),
                        name_prefix: str = "aerial", first_id: int = 0) -> list[Camera]:
    """Oblique aerial views: each of the nx x ny cell centres of the box footprint (on its lowest plane
    along ``up``) is looked at from ``headings`` directions, by a camera ``altitude`` above that plane,
    pitched ``pitch_deg`` below the horizon (90 = straight down). nx * ny * headings cameras, ordered by
    cell (row-major, x fastest) then heading.
    """
    _check(width, height, fov_x_deg)
    if nx < 1 or ny < 1 or headings < 1:
        raise ValueError("nx, ny and headings must be >= 1")
    if not 5.0 <= pitch_deg <= 90.0:
        raise ValueError("pitch_deg must be in [5, 90]")
    F = up_frame(up)
    lo, hi = _local_box(bounds_min, bounds_max, F)
    back = altitude / math.tan(math.radians(pitch_deg)) if pitch_deg < 90.0 else 0.0
    cams = []
    k = 0
    for j in range(ny):
        for i in range(nx):
            tgt = np.array([lo[0] + (i + 0.5) * (hi[0] - lo[0]) / nx, lo[1] + (j + 0.5) * (hi[1] - lo[1]) / ny,
                            lo[2]])
            for h in range(headings):
                a = math.radians(heading_offset_deg) + 2 * math.pi * h / headings
                d = np.array([math.cos(a), math.sin(a), 0.0])  # viewing direction (horizontal part)
                eye = tgt - back * d + np.array([0.0, 0.0, altitude])
                look = tgt if back > 0 else tgt + 1e-3 * d
                cams.append(Camera.look_at(f"{name_prefix}_{k:04d}", eye @ F, look @ F, width=width,
                                           height=height, fov_x_deg=fov_x_deg, up=F[2], id=first_id + k))
                k += 1
    return cams


def street_cameras(bounds_min, bounds_max, n: int | None = None, *, width: int, height: int,
                   paths: list | None = None, spacing: float | None = None, eye_height: float = 1.7,
                   look_down_deg: float = 5.0, side_deg: float = 0.0, fov_x_deg: float = 70.0,
                   up=(0.0, 0.0, 1.0), name_prefix: str = "street", first_id: int = 0) -> list[Camera]:
    """Eye-level views ``eye_height`` above the ground (the box's lowest plane along ``up``).

    With ``paths`` (a list of polylines, each [P, 3] world points on the ground): walk each path every
    ``spacing`` (default: path length / 4) and look forward and backward along it, turned ``side_deg``
    towards alternating sides (0: straight along the path). Without paths: ``n`` cameras on a ring at 80% of
    the box's footprint half-size, looking at the centre (a generic fallback for real scenes).
    """
    _check(width, height, fov_x_deg)
    F = up_frame(up)
    lo, hi = _local_box(bounds_min, bounds_max, F)
    dip = math.tan(math.radians(look_down_deg))
    cams: list[Camera] = []

    def add(eye_loc, dir_loc):
        d = np.asarray(dir_loc, np.float64)
        d = d / np.linalg.norm(d)
        look = eye_loc + d - np.array([0.0, 0.0, dip])
        k = len(cams)
        cams.append(Camera.look_at(f"{name_prefix}_{k:04d}", eye_loc @ F, look @ F, width=width, height=height,
                                   fov_x_deg=fov_x_deg, up=F[2], id=first_id + k))

    if paths is None:
        if n is None or n < 0:
            raise ValueError("n is required (>= 0) when no paths are given")
        c = 0.5 * (lo + hi)
        rx, ry = 0.4 * (hi[0] - lo[0]), 0.4 * (hi[1] - lo[1])
        for k in range(n):
            a = 2 * math.pi * k / max(n, 1)
            eye = np.array([c[0] + rx * math.cos(a), c[1] + ry * math.sin(a), lo[2] + eye_height])
            add(eye, np.array([c[0], c[1], eye[2]]) - eye)
        return cams
    side = math.radians(side_deg)
    for path in paths:
        P = np.asarray(path, np.float64) @ F.T
        if P.ndim != 2 or P.shape[0] < 2 or P.shape[1] != 3:
            raise ValueError("each path must be a [P >= 2, 3] array")
        seg = np.diff(P, axis=0)
        seg[:, 2] = 0.0
        seglen = np.linalg.norm(seg, axis=1)
        total = float(seglen.sum())
        if total <= 0:
            continue
        step = spacing if spacing else total / 4.0
        s_values = np.arange(step / 2, total, step)
        cum = np.concatenate([[0.0], np.cumsum(seglen)])
        for m, s in enumerate(s_values):
            i = min(int(np.searchsorted(cum, s, side="right")) - 1, len(seg) - 1)
            f = (s - cum[i]) / max(seglen[i], 1e-12)
            base = P[i] + f * (P[i + 1] - P[i])
            eye = np.array([base[0], base[1], lo[2] + eye_height])
            fwd = seg[i] / max(seglen[i], 1e-12)
            for sign in (1.0, -1.0):
                a = side * (1 if m % 2 == 0 else -1)
                d = sign * fwd
                rot = np.array([d[0] * math.cos(a) - d[1] * math.sin(a), d[0] * math.sin(a) + d[1] * math.cos(a), 0.0])
                add(eye, rot)
    return cams


def _cross(a, b) -> np.ndarray:  # 3-vectors (np.cross costs ~20 us per call)
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _unit(v) -> np.ndarray:
    return v / math.sqrt(float(v @ v))


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: ``v`` rotated by ``angle`` (radians) about the unit vector ``axis``."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + _cross(axis, v) * s + axis * float(axis @ v) * (1 - c)


def jitter_camera(cam: Camera, *, right: float = 0.0, lift: float = 0.0, forward: float = 0.0,
                  yaw_deg: float = 0.0, pitch_deg: float = 0.0, toward=None, max_turn_deg: float = 0.0,
                  up=(0.0, 0.0, 1.0), name: str | None = None) -> Camera:
    """A nearby view, as the next frame of a capture along the same trajectory would be: the centre moved
    ``right`` / ``forward`` (metres, along the camera's heading projected on the plane normal to ``up``) and
    ``lift`` (along ``up``); the viewing direction turned ``yaw_deg`` about ``up`` (positive: to the right)
    and ``pitch_deg`` (positive: up); then, with ``toward`` (a world point), turned at most ``max_turn_deg``
    further towards it. Intrinsics, size and id are kept; the roll is zero (image up = world ``up``, as
    ``Camera.look_at``). Deterministic; cost O(1)."""
    u = _unit(np.asarray(up, np.float64))
    R = np.asarray(cam.R, np.float64)
    fwd = R[2].copy()
    h = fwd - float(fwd @ u) * u
    if float(h @ h) < 1e-12:  # looking along up: the image's right axis gives the heading
        h = _cross(u, R[0])
    h = _unit(h)
    r = _cross(h, u)
    eye = cam.center + right * r + forward * h + lift * u
    d = _rotate(fwd, u, -math.radians(yaw_deg))
    side = _cross(d, u)
    if float(side @ side) > 1e-18:
        d = _rotate(d, _unit(side), math.radians(pitch_deg))
    if toward is not None and max_turn_deg > 0:
        g = np.asarray(toward, np.float64) - eye
        if float(g @ g) > 1e-18:
            g = _unit(g)
            ax = _cross(d, g)
            sa = math.sqrt(float(ax @ ax))
            if sa > 1e-12:
                d = _rotate(d, ax / sa, min(math.atan2(sa, float(d @ g)), math.radians(max_turn_deg)))
    d = _unit(d)
    if abs(float(d @ u)) > 0.999:  # keep the right axis well defined
        d = _unit(d + 1e-3 * h)
    rr = _unit(_cross(d, u))
    Rn = np.stack([rr, _cross(d, rr), d])  # rows: right, down, forward (as Camera.look_at)
    return Camera(name or cam.name, cam.width, cam.height, cam.fx, cam.fy, Rn, -Rn @ eye, cam.cx, cam.cy, cam.id)


def generate_views(kind: str, bounds_min, bounds_max, count: int, *, width: int, height: int,
                   fov_deg: float = 60.0, up=(0.0, 0.0, 1.0)) -> list[Camera]:
    """``count`` views of one kind (orbit, aerial, street) around a box: the fallback when a scene comes
    without cameras.json. Orbits frame the whole box in every view (``fit="box"``)."""
    if count < 1:
        raise ValueError("count must be >= 1")
    lo, hi = np.asarray(bounds_min, np.float64), np.asarray(bounds_max, np.float64)
    if kind == "orbit":
        return orbit_cameras(lo, hi, count, width=width, height=height, fov_x_deg=fov_deg, up=up, fit="box")
    if kind == "aerial":
        headings = 4
        cells = max(1, math.ceil(count / headings))
        nx = max(1, int(math.ceil(math.sqrt(cells))))
        ny = max(1, math.ceil(cells / nx))
        F = up_frame(up)
        llo, lhi = _local_box(lo, hi, F)
        ext = float(np.max(lhi[:2] - llo[:2])) if len(llo) >= 2 else float(np.max(hi - lo))
        altitude = max(float(lhi[2] - llo[2]) * 1.5, 0.35 * ext)
        cams = aerial_grid_cameras(lo, hi, nx=nx, ny=ny, width=width, height=height, altitude=altitude,
                                   headings=headings, fov_x_deg=fov_deg, up=up)
        return cams[:count]
    if kind == "street":
        return street_cameras(lo, hi, count, width=width, height=height, fov_x_deg=fov_deg, up=up)
    raise ValueError(f"unknown view kind {kind!r} (orbit, aerial, street)")
