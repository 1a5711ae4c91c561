"""Geometry of the objects both regimes use (patches only; texts live with the regime that places them).

Every builder takes a position on the ground (x, y), a yaw about +z and named colours, and returns
``(patches, box)`` where box = (centre [3], full size [3], yaw) is the object's oriented bounding box.
Local frame: x forward (the yaw direction), y left, z up, origin on the ground under the object.
"""

from __future__ import annotations

import math

import numpy as np

from qg_dist.synth.palette import COLORS
from qg_dist.synth.primitives import (Material, Patch, box, cylinder, ellipsoid, frame_from_axis, frustum,
                                      rot_z, sphere)

GLASS = (0.1, 0.12, 0.16)
TYRE = (0.05, 0.05, 0.055)


def rgbof(c) -> tuple:
    return COLORS[c] if isinstance(c, str) else tuple(c)


def M(c, **kw) -> Material:
    return Material(rgbof(c), **kw)


def _world(x, y, yaw, local) -> np.ndarray:
    return np.array([x, y, 0.0]) + rot_z(yaw) @ np.asarray(local, np.float64)


def lbox(x, y, yaw, lc, size, mat, faces="+x-x+y-y+z-z") -> list[Patch]:
    """Box given by its centre in the object's local frame."""
    return box(_world(x, y, yaw, lc), size, yaw, mat, faces=faces)


def wheel(x, y, yaw, lx, ly, r, w, density) -> list[Patch]:
    axis = rot_z(yaw) @ np.array([0.0, 1.0, 0.0])
    base = _world(x, y, yaw, (lx, ly - w / 2, r))
    tm = M(TYRE, density=density, noise=0.02)
    hub = M((0.55, 0.55, 0.57), density=density, noise=0.03, shine=0.5)
    return cylinder(base, r, w, tm, axis=axis, caps="top bottom", cap_mat=hub)


CAR_TYPES = {  # length, width, total height
    "sedan": (4.6, 1.85, 1.45),
    "hatchback": (4.0, 1.8, 1.5),
    "taxi": (4.6, 1.85, 1.65),
    "van": (5.0, 2.0, 2.0),
    "pickup": (5.3, 2.0, 1.85),
}


def car(x, y, yaw, color, kind: str, density: float = 5.0):
    L, W, H = CAR_TYPES[kind]
    body = M(color, density=density, shine=0.7, noise=0.02)
    glass = M(GLASS, density=density, shine=0.9, noise=0.015)
    ps: list[Patch] = []
    if kind in ("sedan", "hatchback", "taxi"):
        ps += lbox(x, y, yaw, (0, 0, 0.65), (L, W, 0.7), body, faces="+x-x+y-y+z")
        if kind == "hatchback":
            cx_, cl = -0.55, 2.3
        else:
            cx_, cl = -0.15, 2.1
        cab = {"+x": glass, "-x": glass, "+y": glass, "-y": glass, "+z": body}
        ps += lbox(x, y, yaw, (cx_, 0, 1.0 + 0.225), (cl, W * 0.9, 0.45), cab, faces="+x-x+y-y+z")
        if kind == "taxi":
            ps += lbox(x, y, yaw, (cx_, 0, 1.55), (0.6, 0.3, 0.2), M("white", density=density * 2), faces="+x-x+y-y+z")
    elif kind == "van":
        band = M(color, density=density, shine=0.6, noise=0.02, pattern="band", pargs=(0.75, 1.25, GLASS))
        ps += lbox(x, y, yaw, (0, 0, 1.15), (L, W, 1.7), {"+x": band, "-x": body, "+y": band, "-y": band,
                                                         "+z": body}, faces="+x-x+y-y+z")
    elif kind == "pickup":
        band = M(color, density=density, shine=0.6, noise=0.02, pattern="band", pargs=(0.8, 1.35, GLASS))
        ps += lbox(x, y, yaw, (2.025, 0, 0.7), (1.25, W, 0.8), body, faces="+x+y-y+z")
        ps += lbox(x, y, yaw, (0.6, 0, 1.075), (1.6, W, 1.55), {"+x": band, "-x": body, "+y": band, "-y": band,
                                                               "+z": body}, faces="+x-x+y-y+z")
        ps += lbox(x, y, yaw, (-1.425, 0, 0.625), (2.45, W, 0.65), {"+x": body, "-x": body, "+y": body,
                                                                   "-y": body, "+z": M("dark grey", density=density)},
                   faces="-x+y-y+z")
    for sx in (-1, 1):
        for sy in (-1, 1):
            ps += wheel(x, y, yaw, sx * (L / 2 - 0.85), sy * (W / 2 - 0.1), 0.34, 0.22, density)
    return ps, (tuple(_world(x, y, yaw, (0, 0, H / 2))), (L, W, H), yaw)


def bus(x, y, yaw, color, density: float = 3.0):
    L, W, H = 11.5, 2.55, 3.1
    side = M(color, density=density, shine=0.5, noise=0.02, pattern="band", pargs=(1.05, 2.15, GLASS))
    front = M(color, density=density, shine=0.5, noise=0.02, pattern="band", pargs=(0.75, 2.45, GLASS))
    body = M(color, density=density, shine=0.5, noise=0.02)
    ps = lbox(x, y, yaw, (0, 0, 0.35 + 2.75 / 2), (L, W, 2.75), {"+x": front, "-x": body, "+y": side,
                                                                "-y": side, "+z": M("white", density=density)},
              faces="+x-x+y-y+z")
    for lx in (-(L / 2 - 2.0), L / 2 - 2.4):
        for sy in (-1, 1):
            ps += wheel(x, y, yaw, lx, sy * (W / 2 - 0.12), 0.5, 0.3, density)
    return ps, (tuple(_world(x, y, yaw, (0, 0, H / 2))), (L, W, H), yaw)


TREE_TYPES = {  # noun, crown colour name, trunk colour
    "oak": ("oak tree", "green", (0.33, 0.22, 0.13)),
    "pine": ("pine tree", "dark green", (0.3, 0.2, 0.12)),
    "birch": ("birch tree", "lime green", (0.86, 0.86, 0.82)),
    "maple": ("maple tree with orange leaves", "orange", (0.32, 0.2, 0.12)),
    "cherry": ("cherry tree with pink blossoms", "pink", (0.3, 0.18, 0.14)),
}


def tree(x, y, kind: str, height: float, density: float = 2.5, *, trunk_r: float | None = None,
         trunk_density: float | None = None):
    """Trunk plus crown; returns (patches, box, crown (centre, size)) so the caller can add foliage inside.
    ``trunk_r`` (default 0.2 pine, 0.13 birch, 0.25 others) and ``trunk_density`` (default 1.5 x
    ``density``) make thin, sparse or dense trunks."""
    _, crown_c, trunk_c = TREE_TYPES[kind]
    foliage = M(crown_c, density=density, noise=0.07, pattern="foliage", flat=0.35, spread=0.7,
                alpha=(0.6, 0.98), low_alpha=0.2)
    bark = M(trunk_c, density=density * 1.5 if trunk_density is None else trunk_density, noise=0.04)
    ps: list[Patch] = []
    if kind == "pine":
        rc = 0.22 * height
        ht = 0.22 * height
        ps += cylinder((x, y, 0), 0.2 if trunk_r is None else trunk_r, ht + 0.5, bark, caps="")
        ps.append(frustum((x, y, 0), np.eye(3), rc, 0.0, ht, height, foliage))
        ps.append(frustum((x, y, 0), np.eye(3), 0.0, rc, ht, ht, foliage))
        crown = ((x, y, (ht + height) / 2), (2 * rc, 2 * rc, height - ht))
    else:
        ht = 0.4 * height
        rz = 0.5 * (height - ht)
        rc = rz * (0.7 if kind == "birch" else 1.15)
        r = (0.13 if kind == "birch" else 0.25) if trunk_r is None else trunk_r
        ps += cylinder((x, y, 0), r, ht + rz * 0.5, bark, caps="")
        ps.append(ellipsoid((x, y, ht + rz), (rc, rc, rz), np.eye(3), foliage))
        crown = ((x, y, ht + rz), (2 * rc, 2 * rc, 2 * rz))
    w = crown[1][0]
    return ps, ((x, y, height / 2), (w, w, height), 0.0), crown, foliage


def street_lamp(x, y, yaw, color, height: float, density: float = 8.0):
    pole = M(color, density=density, shine=0.4, noise=0.02)
    light = M((0.98, 0.95, 0.8), density=density, noise=0.02, alpha=(0.9, 0.995))
    ps: list[Patch] = []
    ps.append(frustum((x, y, 0), np.eye(3), 0.2, 0.1, 0.0, 0.7, pole))
    ps += cylinder((x, y, 0), 0.08, height, pole, caps="top")
    axis = rot_z(yaw) @ np.array([1.0, 0.0, 0.0])
    ps += cylinder(_world(x, y, yaw, (0, 0, height - 0.2)), 0.05, 1.4, pole, axis=axis, caps="")
    ps += lbox(x, y, yaw, (1.45, 0, height - 0.25), (0.65, 0.32, 0.16),
               {"+x": pole, "-x": pole, "+y": pole, "-y": pole, "+z": pole, "-z": light})
    return ps, (tuple(_world(x, y, yaw, (0.8, 0, height / 2))), (2.0, 0.45, height), yaw)


def traffic_light(x, y, yaw, color, density: float = 8.0):
    house = M(color, density=density, noise=0.02, shine=0.3)
    ps = cylinder((x, y, 0), 0.09, 4.3, M("dark grey", density=density), caps="top")
    ps += lbox(x, y, yaw, (0.05, 0, 3.7), (0.32, 0.34, 1.05), house)
    R = frame_from_axis(rot_z(yaw) @ np.array([1.0, 0.0, 0.0]))
    for z, c in ((4.0, (0.95, 0.1, 0.08)), (3.7, (0.98, 0.7, 0.08)), (3.4, (0.1, 0.85, 0.3))):
        ctr = _world(x, y, yaw, (0.22, 0, z))
        ps.append(frustum(ctr, R, 0.0, 0.12, 0.0, 0.0, M(c, density=density * 2, noise=0.02, alpha=(0.95, 0.995))))
    return ps, (tuple(_world(x, y, yaw, (0, 0, 2.2))), (0.5, 0.5, 4.4), yaw)


def mast_traffic_light(x, y, yaw, color, arm: float, density: float = 8.0):
    """Traffic light on a mast arm: a 5.6 m pole at (x, y), an arm ``arm`` metres long towards ``yaw`` at
    5.4 m, and a signal head hanging near its end, its three lights facing local +y (the traffic whose lanes
    the arm spans)."""
    pole = M("dark grey", density=density, noise=0.02, shine=0.3)
    house = M(color, density=density, noise=0.02, shine=0.3)
    ps = cylinder((x, y, 0), 0.11, 5.6, pole, caps="top")
    ps += cylinder(_world(x, y, yaw, (0, 0, 5.4)), 0.06, arm, pole, axis=rot_z(yaw) @ np.array([1.0, 0, 0]),
                   caps="top")
    ps += lbox(x, y, yaw, (arm - 0.3, 0, 4.85), (0.34, 0.32, 1.05), house)
    R = frame_from_axis(rot_z(yaw) @ np.array([0.0, 1.0, 0.0]))
    for z, c in ((5.15, (0.95, 0.1, 0.08)), (4.85, (0.98, 0.7, 0.08)), (4.55, (0.1, 0.85, 0.3))):
        ctr = _world(x, y, yaw, (arm - 0.3, 0.17, z))
        ps.append(frustum(ctr, R, 0.0, 0.12, 0.0, 0.0, M(c, density=density * 2, noise=0.02, alpha=(0.95, 0.995))))
    return ps, (tuple(_world(x, y, yaw, (arm / 2, 0, 2.8))), (arm + 0.3, 0.4, 5.6), yaw)


SIGN_TYPES = {  # shape, plate colour, inner colour (None: plain), plate size (m)
    "stop sign": ("disc", "red", None, 0.38),
    "parking sign": ("square", "blue", None, 0.6),
    "speed limit sign": ("disc", "red", "white", 0.34),
    "one-way sign": ("rect", "black", None, (0.9, 0.3)),
}


def sign_post(x, y, yaw, kind: str, height: float = 2.7, density: float = 8.0):
    """A thin post with a sign plate on top facing ``yaw`` (its normal); grey back."""
    shape, col, inner, size = SIGN_TYPES[kind]
    post = M("silver", density=density, noise=0.02, shine=0.3)
    face = M(col, density=density, noise=0.02, shine=0.2)
    back = M("grey", density=density, noise=0.02)
    ps = cylinder((x, y, 0), 0.035, height, post, caps="top")
    w, h = (2 * size, 2 * size) if shape == "disc" else (size, size) if shape == "square" else size
    if shape == "disc":
        n = rot_z(yaw) @ np.array([1.0, 0.0, 0.0])
        c = np.array([x, y, height - h / 2]) + 0.05 * n
        ps.append(frustum(c, frame_from_axis(n), 0.0, size, 0.0, 0.0, face))
        ps.append(frustum(c, frame_from_axis(-n), 0.0, size, 0.01, 0.01, back))
        if inner:
            ps.append(frustum(c, frame_from_axis(n), 0.0, 0.75 * size, 0.005, 0.005,
                              M(inner, density=density, noise=0.02)))
    else:
        ps += lbox(x, y, yaw, (0.06, 0, height - h / 2), (0.02, w, h), {"+x": face, "-x": back}, faces="+x-x")
        if shape == "rect":  # white arrow band
            ps += lbox(x, y, yaw, (0.072, 0, height - h / 2), (0.002, 0.75 * w, 0.3 * h),
                       M("white", density=density), faces="+x")
    return ps, ((x, y, height / 2), (0.25, max(w, 0.2), height), yaw)


def bollard(x, y, color, height: float = 1.0, radius: float = 0.1, density: float = 12.0):
    """A short post with a white reflective band near the top and a low conical cap."""
    m = M(color, density=density, noise=0.02, shine=0.3,
          pattern="band", pargs=(height - 0.22, height - 0.12, (0.92, 0.92, 0.9)))
    ps = cylinder((x, y, 0), radius, height, m, caps="")
    ps.append(frustum((x, y, height), np.eye(3), radius, 0.0, 0.0, 0.4 * radius, M(color, density=density)))
    return ps, ((x, y, (height + 0.04) / 2), (2 * radius, 2 * radius, height + 0.04), 0.0)


def utility_pole(x, y, yaw, height: float, density: float = 6.0):
    """A wooden pole with a cross-arm (along local y) and two insulators."""
    wood = M((0.36, 0.26, 0.17), density=density, noise=0.04)
    ps = cylinder((x, y, 0), 0.14, height, wood, caps="top")
    ps += lbox(x, y, yaw, (0, 0, height - 0.5), (0.12, 1.8, 0.12), wood)
    for s in (-0.75, 0.75):
        ps += cylinder(_world(x, y, yaw, (0, s, height - 0.44)), 0.04, 0.16, M("white", density=density * 2),
                       caps="top")
    return ps, ((x, y, height / 2), (0.3, 1.8, height), yaw)


def hydrant(x, y, color, density: float = 10.0):
    m = M(color, density=density, noise=0.03, shine=0.4)
    ps = cylinder((x, y, 0), 0.14, 0.62, m, caps="")
    ps.append(sphere((x, y, 0.62), 0.15, m))
    for sgn in (-1, 1):
        ps += cylinder((x, y, 0.42), 0.06, 0.12, m, axis=(sgn, 0, 0), caps="top")
    return ps, ((x, y, 0.4), (0.55, 0.35, 0.8), 0.0)


def bench(x, y, yaw, color, density: float = 8.0):
    wood = M(color, density=density, noise=0.04)
    metal = M("dark grey", density=density, noise=0.02, shine=0.3)
    ps = lbox(x, y, yaw, (0, 0, 0.45), (1.8, 0.45, 0.05), wood)
    ps += lbox(x, y, yaw, (0, 0.21, 0.72), (1.8, 0.05, 0.42), wood)
    for lx in (-0.8, 0.8):
        ps += lbox(x, y, yaw, (lx, 0, 0.215), (0.06, 0.45, 0.43), metal, faces="+x-x+y-y")
    return ps, (tuple(_world(x, y, yaw, (0, 0, 0.47))), (1.9, 0.55, 0.95), yaw)


def fountain(x, y, color, density: float = 3.0):
    stone = M(color, density=density, noise=0.04)
    water = M((0.35, 0.55, 0.78), density=density, noise=0.04, shine=0.9, alpha=(0.45, 0.85), low_alpha=0.2)
    jet = M((0.85, 0.92, 1.0), density=density * 2, noise=0.04, alpha=(0.15, 0.5), low_alpha=0.3, flat=0.3)
    I = np.eye(3)
    ps = [frustum((x, y, 0), I, 3.2, 3.2, 0.0, 0.6, stone),
          frustum((x, y, 0), I, 2.9, 2.9, 0.0, 0.6, stone),
          frustum((x, y, 0), I, 2.9, 3.2, 0.6, 0.6, stone),
          frustum((x, y, 0), I, 0.0, 2.9, 0.42, 0.42, water)]
    ps += cylinder((x, y, 0), 0.3, 1.6, stone, caps="")
    ps.append(frustum((x, y, 0), I, 0.3, 1.1, 1.5, 1.85, stone))
    ps.append(frustum((x, y, 0), I, 0.0, 1.0, 1.78, 1.78, water))
    ps.append(ellipsoid((x, y, 2.35), (0.3, 0.3, 0.65), I, jet))
    return ps, ((x, y, 1.5), (6.4, 6.4, 3.0), 0.0)


def kiosk(x, y, yaw, color, density: float = 3.0):
    wall = M(color, density=density, noise=0.03)
    front = M(color, density=density, noise=0.03, pattern="band", pargs=(1.0, 2.0, (0.2, 0.22, 0.25)))
    roof = M("white", density=density, noise=0.03)
    ps = lbox(x, y, yaw, (0, 0, 1.3), (3.2, 2.6, 2.6), {"+x": front, "-x": wall, "+y": wall, "-y": wall,
                                                       "+z": roof}, faces="+x-x+y-y+z")
    ps += lbox(x, y, yaw, (0.2, 0, 2.69), (3.9, 3.2, 0.18), roof)
    return ps, (tuple(_world(x, y, yaw, (0.1, 0, 1.4))), (3.9, 3.2, 2.8), yaw)


STATUE_MATERIALS = {"bronze": ("bronze", 0.6), "gold": ("gold", 0.8), "white marble": ("white", 0.2),
                    "black stone": ("black", 0.3)}


def statue(x, y, yaw, material: str, density: float = 6.0):
    cname, sh = STATUE_MATERIALS[material]
    fig = M(cname, density=density, noise=0.04, shine=sh)
    ped = M((0.6, 0.6, 0.58), density=density * 0.5, noise=0.03)
    ps = lbox(x, y, yaw, (0, 0, 0.8), (1.5, 1.5, 1.6), ped, faces="+x-x+y-y+z")
    I = np.eye(3)
    ps.append(ellipsoid((x, y, 2.45), (0.38, 0.3, 0.85), I, fig))
    ps.append(sphere((x, y, 3.55), 0.26, fig))
    arm = frame_from_axis(rot_z(yaw) @ np.array([0.6, 0.0, 0.8]))
    ps.append(ellipsoid(_world(x, y, yaw, (0.35, 0, 3.0)), (0.12, 0.12, 0.55), arm, fig))
    return ps, ((x, y, 1.9), (1.6, 1.6, 3.85), yaw)


def radial(n: int, r: float, phase: float = 0.0) -> list[tuple[float, float, float]]:
    """n points on a circle: (dx, dy, angle towards the centre)."""
    out = []
    for k in range(n):
        a = phase + 2 * math.pi * k / n
        out.append((r * math.cos(a), r * math.sin(a), a + math.pi))
    return out
