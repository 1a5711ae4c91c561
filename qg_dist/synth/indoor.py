"""A room with a table of small objects (the tabletop / "figurines" regime, ~10^5 Gaussians typical).

Room 6 m x 5 m (x east, y north, z up), walls 2.8 m, wooden floor, a window on the north wall; furniture
(table, chairs, bookshelf with books, rug, sofa, potted plant, floor lamp) and 12-16 small objects on the
table (mugs, vases, fruit, books, toys, ...), each a distinct shape/colour. The layout does not grow with N:
more Gaussians make it denser.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from qg_dist.cameras.generate import orbit_cameras
from qg_dist.cameras.model import Camera
from qg_dist.synth import objects as ob
from qg_dist.synth.layout import InstanceSpec, Layout, Regime, join, r1
from qg_dist.synth.nuisances import add_nuisances
from qg_dist.synth.objects import M, lbox
from qg_dist.synth.palette import TOY_COLORS
from qg_dist.synth.primitives import (Material, box, cylinder, ellipsoid, frame_from_axis, frustum, rect, rot_z,
                                      sphere)

ROOM = (6.0, 5.0, 2.8)
TABLE_C = (3.0, 2.4)
TABLE_SIZE = (1.9, 1.05)
TABLE_H = 0.76
D_SMALL = 60.0  # relative density of small objects
D_FURN = 6.0


def _frust_stack(x, y, z0, profile, mat):
    """Surface of revolution through (r, z) points (z from the base at z0)."""
    out = []
    for (ra, za), (rb, zb) in zip(profile[:-1], profile[1:]):
        out.append(frustum((x, y, z0), np.eye(3), ra, rb, za, zb, mat))
    return out


# each small-object builder: (x, y, z0 table height, yaw, colour, rng) -> (patches, box, noun, extra attrs)
def mug(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, shine=0.6, noise=0.02)
    h, r = 0.1, 0.045
    ps = [frustum((x, y, z0), np.eye(3), r, r, 0, h, m), frustum((x, y, z0), np.eye(3), r - 0.005, r - 0.005, 0.01, h, m),
          frustum((x, y, z0), np.eye(3), r - 0.005, r, h, h, m), frustum((x, y, z0), np.eye(3), 0, r, 0.0, 0.0, m),
          frustum((x, y, z0), np.eye(3), 0, r - 0.005, 0.012, 0.012, M((0.25, 0.15, 0.08), density=D_SMALL))]
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    ps.append(ellipsoid((x + d[0] * (r + 0.018), y + d[1] * (r + 0.018), z0 + 0.05), (0.012, 0.03, 0.035),
                        frame_from_axis((0, 0, 1)) @ rot_z(yaw), m))
    return ps, ((x, y, z0 + h / 2), (0.13, 0.1, h), yaw), "mug", {"height_m": h}


def vase(x, y, z0, yaw, color, rng):
    s = float(rng.uniform(0.7, 1.25))
    m = M(color, density=D_SMALL, shine=0.7, noise=0.02)
    prof = [(0.0, 0.0), (0.055 * s, 0.0), (0.085 * s, 0.09 * s), (0.07 * s, 0.18 * s), (0.035 * s, 0.26 * s),
            (0.034 * s, 0.3 * s), (0.045 * s, 0.32 * s)]
    h = 0.32 * s
    return _frust_stack(x, y, z0, prof, m), ((x, y, z0 + h / 2), (0.17 * s, 0.17 * s, h), 0.0), "vase", \
        {"height_m": r1(h * 100) / 100, "size": "tall" if s > 1.1 else "small" if s < 0.85 else ""}


def bowl(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, shine=0.5, noise=0.02)
    ps = [ellipsoid((x, y, z0 + 0.075), (0.12, 0.12, 0.075), np.eye(3), m, zrange=(-1.0, 0.0)),
          ellipsoid((x, y, z0 + 0.078), (0.112, 0.112, 0.07), np.eye(3), m, zrange=(-1.0, 0.0))]
    return ps, ((x, y, z0 + 0.04), (0.24, 0.24, 0.08), 0.0), "bowl", {}


def apple(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, shine=0.6, noise=0.03)
    ps = [sphere((x, y, z0 + 0.04), 0.04, m)]
    ps += cylinder((x, y, z0 + 0.075), 0.004, 0.02, M("brown", density=D_SMALL), caps="top")
    return ps, ((x, y, z0 + 0.045), (0.08, 0.08, 0.09), 0.0), "apple", {}


def orange_fruit(x, y, z0, yaw, color, rng):
    return [sphere((x, y, z0 + 0.042), 0.042, M("orange", density=D_SMALL, noise=0.03, shine=0.3))], \
        ((x, y, z0 + 0.042), (0.084, 0.084, 0.084), 0.0), "orange fruit", {}


def banana(x, y, z0, yaw, color, rng):
    R = rot_z(yaw) @ frame_from_axis((1.0, 0.0, 0.25))
    ps = [ellipsoid((x, y, z0 + 0.022), (0.022, 0.025, 0.1), R, M("yellow", density=D_SMALL, noise=0.03))]
    return ps, ((x, y, z0 + 0.025), (0.2, 0.05, 0.05), yaw), "banana", {}


def book(x, y, z0, yaw, color, rng):
    cover = M(color, density=D_SMALL, noise=0.02)
    pages = M("cream", density=D_SMALL, noise=0.02)
    ps = lbox(x, y, yaw, (0, 0, z0 + 0.016), (0.23, 0.16, 0.032),
              {"+x": cover, "-x": pages, "+y": pages, "-y": pages, "+z": cover}, faces="+x-x+y-y+z")
    return ps, ((x, y, z0 + 0.016), (0.23, 0.16, 0.032), yaw), "book", {}


def toy_car(x, y, z0, yaw, color, rng):
    body = M(color, density=D_SMALL, shine=0.7, noise=0.02)
    ps = lbox(x, y, yaw, (0, 0, z0 + 0.03), (0.15, 0.07, 0.03), body, faces="+x-x+y-y+z")
    ps += lbox(x, y, yaw, (-0.01, 0, z0 + 0.055), (0.07, 0.06, 0.022),
               {"+x": M(ob.GLASS, density=D_SMALL), "-x": M(ob.GLASS, density=D_SMALL),
                "+y": M(ob.GLASS, density=D_SMALL), "-y": M(ob.GLASS, density=D_SMALL), "+z": body},
               faces="+x-x+y-y+z")
    axis = rot_z(yaw) @ np.array([0.0, 1.0, 0.0])
    tyre = M(ob.TYRE, density=D_SMALL)
    for sx in (-1, 1):
        for sy in (-1, 1):
            base = np.array([x, y, z0 + 0.014]) + rot_z(yaw) @ np.array([sx * 0.05, sy * 0.035 - 0.006, 0.0])
            ps += cylinder(base, 0.014, 0.012, tyre, axis=axis, caps="top bottom")
    return ps, ((x, y, z0 + 0.035), (0.15, 0.08, 0.07), yaw), "toy car", {}


def rubber_duck(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, shine=0.4)
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    ps = [ellipsoid((x, y, z0 + 0.03), (0.05, 0.038, 0.032), rot_z(yaw), m),
          sphere((x + d[0] * 0.03, y + d[1] * 0.03, z0 + 0.075), 0.024, m)]
    ps.append(frustum((x + d[0] * 0.05, y + d[1] * 0.05, z0 + 0.072), frame_from_axis(d), 0.01, 0.0, 0.0, 0.02,
                      M("orange", density=D_SMALL)))
    return ps, ((x, y, z0 + 0.05), (0.11, 0.08, 0.1), yaw), "rubber duck", {}


def teddy_bear(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.05, flat=0.2)
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    e = rot_z(yaw) @ np.array([0, 1.0, 0])
    ps = [ellipsoid((x, y, z0 + 0.06), (0.05, 0.06, 0.065), rot_z(yaw), m), sphere((x, y, z0 + 0.15), 0.042, m)]
    for s in (-1, 1):
        ps.append(sphere((x + e[0] * s * 0.03, y + e[1] * s * 0.03, z0 + 0.19), 0.014, m))
        ps.append(sphere((x + d[0] * 0.04 + e[0] * s * 0.035, y + d[1] * 0.04 + e[1] * s * 0.035, z0 + 0.02),
                         0.022, m))
    ps.append(sphere((x + d[0] * 0.038, y + d[1] * 0.038, z0 + 0.145), 0.014, M("beige", density=D_SMALL)))
    return ps, ((x, y, z0 + 0.1), (0.12, 0.13, 0.2), yaw), "teddy bear", {}


def snowman(x, y, z0, yaw, color, rng):
    w = M("white", density=D_SMALL, noise=0.02)
    ps = [sphere((x, y, z0 + 0.045), 0.045, w), sphere((x, y, z0 + 0.115), 0.032, w)]
    ps += cylinder((x, y, z0 + 0.14), 0.022, 0.035, M(color, density=D_SMALL), caps="top")
    ps.append(frustum((x, y, z0 + 0.14), np.eye(3), 0.0, 0.034, 0.0, 0.0, M(color, density=D_SMALL)))
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    ps.append(frustum((x + d[0] * 0.03, y + d[1] * 0.03, z0 + 0.118), frame_from_axis(d), 0.007, 0.0, 0, 0.025,
                      M("orange", density=D_SMALL)))
    return ps, ((x, y, z0 + 0.09), (0.09, 0.09, 0.18), yaw), "snowman figurine", {"hat": color}


def toy_block(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02)
    ps = box((x, y, z0 + 0.03), (0.06, 0.06, 0.06), yaw, m, faces="+x-x+y-y+z")
    return ps, ((x, y, z0 + 0.03), (0.06, 0.06, 0.06), yaw), "toy block", {}


def ball(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, pattern="stripes", pargs=(0.09, (0.95, 0.95, 0.95)), shine=0.5)
    return [sphere((x, y, z0 + 0.065), 0.065, m)], ((x, y, z0 + 0.065), (0.13, 0.13, 0.13), 0.0), "ball", {}


def bottle(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, shine=0.9, alpha=(0.45, 0.85), low_alpha=0.15)
    prof = [(0.0, 0.0), (0.035, 0.0), (0.035, 0.17), (0.013, 0.22), (0.013, 0.27), (0.0, 0.27)]
    return _frust_stack(x, y, z0, prof, m), ((x, y, z0 + 0.135), (0.07, 0.07, 0.27), 0.0), "bottle", {}


def candle(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02)
    ps = cylinder((x, y, z0), 0.026, 0.12, m, caps="top")
    ps.append(ellipsoid((x, y, z0 + 0.14), (0.007, 0.007, 0.015), np.eye(3),
                        M((1.0, 0.85, 0.3), density=D_SMALL * 3, alpha=(0.5, 0.9))))
    return ps, ((x, y, z0 + 0.075), (0.06, 0.06, 0.15), 0.0), "candle", {}


def teapot(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, shine=0.7)
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    ps = [ellipsoid((x, y, z0 + 0.07), (0.085, 0.085, 0.07), np.eye(3), m),
          frustum((x + d[0] * 0.07, y + d[1] * 0.07, z0 + 0.05), frame_from_axis(d + np.array([0, 0, 1.2])),
                  0.018, 0.008, 0.0, 0.08, m),
          ellipsoid((x - d[0] * 0.095, y - d[1] * 0.095, z0 + 0.075), (0.012, 0.012, 0.04), np.eye(3), m)]
    ps += cylinder((x, y, z0 + 0.13), 0.03, 0.02, m, caps="top")
    ps.append(sphere((x, y, z0 + 0.158), 0.01, m))
    return ps, ((x, y, z0 + 0.085), (0.23, 0.17, 0.17), yaw), "teapot", {}


def toy_robot(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, shine=0.5)
    g = M("silver", density=D_SMALL, shine=0.6)
    ps = lbox(x, y, yaw, (0, 0, z0 + 0.04), (0.04, 0.06, 0.08), g, faces="+x-x+y-y")
    ps += lbox(x, y, yaw, (0, 0, z0 + 0.11), (0.05, 0.08, 0.07), m)
    ps += lbox(x, y, yaw, (0, 0, z0 + 0.17), (0.045, 0.05, 0.045), m)
    ps += lbox(x, y, yaw, (0.024, 0, z0 + 0.175), (0.002, 0.03, 0.01), M((0.2, 0.9, 1.0), density=D_SMALL))
    return ps, ((x, y, z0 + 0.1), (0.06, 0.1, 0.2), yaw), "toy robot", {}


def desk_lamp(x, y, z0, yaw, color, rng):
    m = M(color, density=D_SMALL, noise=0.02, shine=0.5)
    d = rot_z(yaw) @ np.array([1.0, 0, 0])
    ps = [frustum((x, y, z0), np.eye(3), 0.0, 0.07, 0.012, 0.012, m), frustum((x, y, z0), np.eye(3), 0.07, 0.07, 0, 0.012, m)]
    ps += cylinder((x, y, z0 + 0.012), 0.008, 0.3, m, caps="")
    top = np.array([x + d[0] * 0.04, y + d[1] * 0.04, z0 + 0.3])
    axis = -(d * 0.6) + np.array([0, 0, 1.0])
    ps.append(frustum(top, frame_from_axis(axis), 0.075, 0.02, -0.09, 0.0, m))
    ps.append(frustum(top, frame_from_axis(axis), 0.0, 0.07, -0.085, -0.085, M((1.0, 0.95, 0.8), density=D_SMALL)))
    return ps, ((x, y, z0 + 0.17), (0.16, 0.16, 0.34), yaw), "desk lamp", {}


def cactus(x, y, z0, yaw, color, rng):
    pot = M(color, density=D_SMALL, noise=0.03)
    green = M((0.2, 0.5, 0.2), density=D_SMALL, noise=0.05)
    ps = [frustum((x, y, z0), np.eye(3), 0.04, 0.055, 0.0, 0.08, pot), frustum((x, y, z0), np.eye(3), 0, 0.05, 0.07, 0.07,
                                                                                M("brown", density=D_SMALL))]
    ps.append(ellipsoid((x, y, z0 + 0.14), (0.03, 0.03, 0.075), np.eye(3), green))
    e = rot_z(yaw) @ np.array([0, 1.0, 0])
    ps.append(ellipsoid((x + e[0] * 0.035, y + e[1] * 0.035, z0 + 0.16), (0.015, 0.015, 0.035), np.eye(3), green))
    return ps, ((x, y, z0 + 0.11), (0.11, 0.11, 0.22), 0.0), f"cactus in a {color} pot", {"pot": color}


SMALL = {  # builder, footprint radius, allowed colours (None: the builder decides)
    "mug": (mug, 0.07, TOY_COLORS), "vase": (vase, 0.1, TOY_COLORS), "bowl": (bowl, 0.13, TOY_COLORS),
    "apple": (apple, 0.05, ["red", "green", "lime green"]), "orange fruit": (orange_fruit, 0.05, ["orange"]),
    "banana": (banana, 0.1, ["yellow"]), "book": (book, 0.14, TOY_COLORS), "toy car": (toy_car, 0.09, TOY_COLORS),
    "rubber duck": (rubber_duck, 0.07, ["yellow", "pink", "orange", "blue"]),
    "teddy bear": (teddy_bear, 0.08, ["brown", "tan", "pink", "white"]),
    "snowman figurine": (snowman, 0.06, ["black", "red", "blue", "green"]), "toy block": (toy_block, 0.05, TOY_COLORS),
    "ball": (ball, 0.08, TOY_COLORS), "bottle": (bottle, 0.05, ["green", "blue", "teal", "brown"]),
    "candle": (candle, 0.04, ["white", "red", "cream", "purple"]), "teapot": (teapot, 0.12, TOY_COLORS),
    "toy robot": (toy_robot, 0.07, TOY_COLORS), "desk lamp": (desk_lamp, 0.09, TOY_COLORS),
    "cactus": (cactus, 0.06, ["terracotta", "white", "blue", "yellow"]),
}
COLORLESS = {"orange fruit", "banana", "snowman figurine", "cactus"}


class _Room:
    def __init__(self, n: int, seed: int):
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0x1D0]))
        self.L = Layout("indoor")

    def inst(self, category, attrs, cands, bx, patches, occluder=False):
        c, s, yaw = bx
        spec = InstanceSpec(category, attrs, cands, tuple(map(float, c)), tuple(map(float, s)), float(yaw), occluder)
        lab = self.L.add(spec, patches)
        if occluder:
            self.L.occlude(lab, c, s, yaw)
        return lab

    def room(self):
        X, Y, Z = ROOM
        rng = self.rng
        floor = Material((0.55, 0.37, 0.22), noise=0.03, pattern="planks", pargs=(0.16,), density=1.0, shine=0.3)
        wallc = [(0.86, 0.84, 0.78), (0.7, 0.78, 0.85), (0.85, 0.8, 0.7), (0.78, 0.85, 0.76)][int(rng.integers(4))]
        wall = Material(wallc, noise=0.02, density=0.6)
        win = Material(wallc, noise=0.02, density=0.6, pattern="band", pargs=(0.9, 2.2, (0.92, 0.95, 1.0)))
        self.L.add(None, [rect((0, 0, 0), (X, 0, 0), (0, Y, 0), floor),
                          rect((0, 0, 0), (X, 0, 0), (0, 0, Z), wall), rect((X, Y, 0), (-X, 0, 0), (0, 0, Z), win),
                          rect((0, Y, 0), (0, -Y, 0), (0, 0, Z), wall), rect((X, 0, 0), (0, Y, 0), (0, 0, Z), wall)])
        base = Material((0.95, 0.95, 0.93), density=2.0)
        self.L.add(None, [rect((0, 0.01, 0), (X, 0, 0), (0, 0, 0.1), base), rect((0.01, Y, 0), (0, -Y, 0), (0, 0, 0.1), base),
                          rect((X - 0.01, 0, 0), (0, Y, 0), (0, 0, 0.1), base)])

    def furniture(self):
        """Table, rug, chairs, bookshelf with books, sofa, potted plant and floor lamp (in this order: the
        random stream is drawn in it)."""
        self.table()
        self.rug()
        self.chairs()
        self.bookshelf()
        self.sofa()
        self.plant()
        self.floor_lamp()

    def table(self):
        """The table in the middle of the room (its top occludes)."""
        rng = self.rng
        tx, ty = TABLE_C
        sx, sy = TABLE_SIZE
        wood_name = ["brown", "tan", "white", "black"][int(rng.integers(4))]
        wood = M(wood_name, density=D_FURN, noise=0.03, shine=0.4)
        ps = box((tx, ty, TABLE_H - 0.025), (sx, sy, 0.05), 0.0, wood)
        for ax in (-1, 1):
            for ay in (-1, 1):
                ps += box((tx + ax * (sx / 2 - 0.08), ty + ay * (sy / 2 - 0.08), (TABLE_H - 0.05) / 2),
                          (0.06, 0.06, TABLE_H - 0.05), 0.0, wood, faces="+x-x+y-y")
        lab = self.inst("table", {"color": wood_name}, [f"{wood_name} table", "table"],
                        ((tx, ty, TABLE_H / 2), (sx, sy, TABLE_H), 0.0), ps)
        self.L.occlude(lab, (tx, ty, TABLE_H - 0.025), (sx, sy, 0.05), 0.0)

    def rug(self):
        """Under the table."""
        tx, ty = TABLE_C
        rug = ["red", "blue", "beige", "green", "grey"][int(self.rng.integers(5))]
        self.inst("rug", {"color": rug}, [f"{rug} rug"],
                  ((tx, ty, 0.005), (3.0, 2.2, 0.01), 0.0),
                  [rect((tx - 1.5, ty - 1.1, 0.006), (3.0, 0, 0), (0, 2.2, 0),
                        M(rug, density=1.2, noise=0.05, pattern="stripes", pargs=(0.5, (0.9, 0.85, 0.7))))])

    def chairs(self):
        """One on each long side of the table, facing it."""
        tx, ty = TABLE_C
        sx, sy = TABLE_SIZE
        chair_cols = list(self.rng.permutation(["red", "blue", "green", "yellow", "white", "black", "orange"]))
        for k, (cx, cy, yaw) in enumerate([(tx, ty - sy / 2 - 0.35, math.pi / 2), (tx, ty + sy / 2 + 0.35, -math.pi / 2)]):
            c = str(chair_cols[k])
            m = M(c, density=D_FURN, noise=0.03)
            ps = lbox(cx, cy, yaw, (0, 0, 0.46), (0.45, 0.45, 0.04), m)
            ps += lbox(cx, cy, yaw, (-0.21, 0, 0.72), (0.04, 0.45, 0.5), m)
            for ax in (-1, 1):
                for ay in (-1, 1):
                    ps += lbox(cx, cy, yaw, (ax * 0.19, ay * 0.19, 0.22), (0.04, 0.04, 0.44), m, faces="+x-x+y-y")
            side = "south" if k == 0 else "north"
            lab = self.inst("chair", {"color": c}, [f"{c} chair", f"{c} chair on the {side} side of the table"],
                            ((cx, cy, 0.49), (0.47, 0.47, 0.98), yaw), ps)
            self.L.occlude(lab, (cx, cy, 0.46), (0.45, 0.45, 0.04), yaw)

    def bookshelf(self):
        """On the west wall, with two shelves of books (background)."""
        rng = self.rng
        shelf = M("brown", density=D_FURN, noise=0.03)
        bx, by = 0.22, 1.2
        ps = lbox(bx, by, 0.0, (0, 0, 0.9), (0.4, 1.2, 1.8), {"+x": M((0.2, 0.14, 0.1), density=D_FURN),
                                                            "-x": shelf, "+y": shelf, "-y": shelf, "+z": shelf},
                  faces="+x+y-y+z")
        for z in (0.02, 0.6, 1.2):
            ps += lbox(bx, by, 0.0, (0, 0, z + 0.02), (0.4, 1.18, 0.04), shelf, faces="+z+x")
        lab = self.inst("bookshelf", {"color": "brown"}, ["bookshelf", "brown bookshelf"],
                        ((bx, by, 0.9), (0.4, 1.2, 1.8), 0.0), ps)
        self.L.occlude(lab, (bx - 0.05, by, 0.9), (0.3, 1.2, 1.8), 0.0)
        for z in (0.64, 1.24):
            y = by - 0.5
            while y < by + 0.5:
                w = float(rng.uniform(0.03, 0.06))
                h = float(rng.uniform(0.2, 0.32))
                c = TOY_COLORS[int(rng.integers(len(TOY_COLORS)))]
                self.L.add(None, box((bx + 0.03, y + w / 2, z + h / 2), (0.24, w, h), 0.0, M(c, density=D_FURN * 2),
                                     faces="+x+y-y+z"))
                y += w + 0.004

    def sofa(self):
        """Against the east wall."""
        sc = ["grey", "navy", "green", "beige", "red"][int(self.rng.integers(5))]
        m = M(sc, density=D_FURN, noise=0.04, flat=0.15)
        sx0, sy0 = 5.5, 2.5
        ps = lbox(sx0, sy0, math.pi, (0, 0, 0.22), (0.85, 2.0, 0.44), m)
        ps += lbox(sx0, sy0, math.pi, (-0.33, 0, 0.6), (0.2, 2.0, 0.45), m, faces="+x-x+y-y+z")
        for s in (-1, 1):
            ps += lbox(sx0, sy0, math.pi, (0, s * 0.9, 0.55), (0.85, 0.2, 0.25), m, faces="+x-x+y-y+z")
        lab = self.inst("sofa", {"color": sc}, [f"{sc} sofa", "sofa"], ((sx0, sy0, 0.4), (0.85, 2.0, 0.82), math.pi), ps)
        self.L.occlude(lab, (sx0, sy0, 0.3), (0.8, 1.95, 0.6), 0.0)

    def plant(self):
        """Potted plant in the north-east corner."""
        pot = M("terracotta", density=D_FURN, noise=0.03)
        leaves = M("green", density=D_FURN * 2, noise=0.08, pattern="foliage", flat=0.3, spread=0.7, alpha=(0.6, 0.98))
        px, py = 5.4, 4.4
        ps = [frustum((px, py, 0), np.eye(3), 0.17, 0.22, 0.0, 0.4, pot),
              ellipsoid((px, py, 0.95), (0.35, 0.35, 0.55), np.eye(3), leaves)]
        ps += cylinder((px, py, 0.3), 0.03, 0.4, M("brown", density=D_FURN), caps="")
        lab = self.inst("plant", {"pot": "terracotta"}, ["potted plant", "potted plant in the corner"],
                        ((px, py, 0.75), (0.7, 0.7, 1.5), 0.0), ps)
        self.L.add_interior(lab, "ellipsoid", (px, py, 0.95), (0.7, 0.7, 1.1), leaves, 0.5)

    def floor_lamp(self):
        """In the south-east corner."""
        lc = ["white", "black", "gold", "silver"][int(self.rng.integers(4))]
        lm = M(lc, density=D_FURN * 2, noise=0.02, shine=0.5)
        lx, ly = 5.4, 0.5
        ps = [frustum((lx, ly, 0), np.eye(3), 0.0, 0.18, 0.02, 0.02, lm), frustum((lx, ly, 0), np.eye(3), 0.18, 0.18, 0, 0.02, lm)]
        ps += cylinder((lx, ly, 0.02), 0.015, 1.45, lm, caps="")
        ps.append(frustum((lx, ly, 1.35), np.eye(3), 0.25, 0.14, 0.0, 0.3, M("cream", density=D_FURN * 2, alpha=(0.6, 0.95))))
        self.inst("floor lamp", {"color": lc}, ["floor lamp", f"{lc} floor lamp"], ((lx, ly, 0.83), (0.5, 0.5, 1.66), 0.0), ps)

    def tabletop(self):
        rng = self.rng
        names = list(SMALL)
        n_obj = int(rng.integers(12, 17))
        chosen = [names[i] for i in rng.permutation(len(names))[:n_obj]]
        # a few duplicates of a kind in different colours make the texts work (e.g. "red mug", "blue mug")
        for extra in ("mug", "apple", "book"):
            if rng.random() < 0.6:
                chosen.append(extra)
        tx, ty = TABLE_C
        sx, sy = TABLE_SIZE
        placed: list[tuple[float, float, float]] = []
        used_colors: Counter = Counter()
        items = []
        for name in chosen:
            build, rad, colors = SMALL[name]
            for _ in range(200):
                x = tx + rng.uniform(-sx / 2 + rad + 0.03, sx / 2 - rad - 0.03)
                y = ty + rng.uniform(-sy / 2 + rad + 0.03, sy / 2 - rad - 0.03)
                if all(math.hypot(x - a, y - b) > rad + r + 0.03 for a, b, r in placed):
                    break
            else:
                continue
            avail = [c for c in colors if used_colors[(name, c)] == 0] or list(colors)
            color = avail[int(rng.integers(len(avail)))]
            used_colors[(name, color)] += 1
            placed.append((x, y, rad))
            ps, bx, noun, extra = build(x, y, TABLE_H, float(rng.uniform(0, 2 * math.pi)), color, rng)
            items.append((name, color, ps, bx, noun, extra))
        l1 = Counter()
        for name, color, ps, bx, noun, extra in items:
            l1[self._l1(name, color, noun)] += 1
        for k, (name, color, ps, bx, noun, extra) in enumerate(items):
            c1 = self._l1(name, color, noun)
            size = extra.pop("size", "")
            x, y = bx[0][0], bx[0][1]
            # nearest neighbour with a unique first text, for "next to the ..." phrases
            best, bd = None, 1e9
            for j, (n2, c2, _, b2, no2, _) in enumerate(items):
                t2 = self._l1(n2, c2, no2)
                if j == k or l1[t2] != 1:
                    continue
                d = math.hypot(b2[0][0] - x, b2[0][1] - y)
                if d < bd:
                    best, bd = t2, d
            side = ("west" if x < tx else "east")
            cands = [c1, join(size, c1), f"{c1} on the {side} end of the table"]
            if best:
                cands.append(f"{c1} next to the {best}")
            attrs = {"color": color, **extra}
            self.inst(name if name != "orange fruit" else "fruit", attrs, cands, bx, ps)

    @staticmethod
    def _l1(name, color, noun):
        return noun if name in COLORLESS else f"{color} {noun}"

    def build(self) -> Layout:
        self.room()
        self.furniture()
        self.tabletop()
        L = self.L
        X, Y, Z = ROOM
        L.bounds_min = np.array([0.0, 0.0, 0.0])
        L.bounds_max = np.array([X, Y, Z])
        add_nuisances(L, np.array([0.3, 0.3, 0.0]), np.array([X - 0.3, Y - 0.3, 0.0]), outdoor=False)
        return L


def indoor_layout(n: int, seed: int) -> Layout:
    return _Room(n, seed).build()


def indoor_camera_pool(L: Layout, width: int, height: int) -> list[Camera]:
    """Orbits around the table at three radii and elevations (inside the room), plus corner views."""
    tx, ty = TABLE_C
    X, Y, Z = ROOM
    c = np.array([tx, ty, TABLE_H + 0.08])
    cams: list[Camera] = []
    for k, (dist, el) in enumerate([(1.0, 55.0), (1.5, 35.0), (2.0, 22.0), (1.3, 70.0)]):
        ring = orbit_cameras(c - 0.05, c + 0.05, 16, width=width, height=height, fov_x_deg=60.0, elevation_deg=el,
                             distance=dist, start_azimuth_deg=11.25 * k, name_prefix=f"orbit{k}")
        cams += [cam for cam in ring if 0.25 < cam.center[0] < X - 0.25 and 0.25 < cam.center[1] < Y - 0.25
                 and cam.center[2] < Z - 0.1]
    for k, (x, y) in enumerate([(0.4, 0.4), (X - 0.4, 0.4), (X - 0.4, Y - 0.4), (0.4, Y - 0.4), (X / 2, 0.3),
                                (X / 2, Y - 0.3), (0.5, Y / 2), (X - 1.2, Y / 2)]):
        cams.append(Camera.look_at(f"room_{k:04d}", (x, y, 1.7), (tx, ty, 0.6), width=width, height=height,
                                   fov_x_deg=70.0))
    return cams


REGIME = Regime(layout=indoor_layout, camera_pool=indoor_camera_pool, size=(800, 600), cameras=lambda L: 48)
