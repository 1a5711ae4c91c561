"""One street crossed by an avenue (the sparse street regime): the same street at every N, denser as N grows.

Layout (x east, y north, z up, metres): the main street runs along x from 0 to LEN: asphalt |y| < RH (a
travel lane each way and a parking lane by each kerb), sidewalks RH < |y| < FRONT standing KERB above the
road. An avenue crosses it at x = XC (drawn per seed). Behind each sidewalk a row of buildings, façades on
|y| = FRONT (a few set back), neighbours sharing a wall more often than not, otherwise an alley between them.
On the sidewalks: trees (a thin trunk and a crown), street lamps (pole, arm and head over the road; on each
side one stands next to a tree, inside its crown), sign posts, wooden utility poles carrying a cable, benches
against the walls; at the corners traffic lights (some on a mast arm over the road) and a row of bollards.
Cars park by the kerbs (some bumper to bumper, all touching the kerb), a car in an alley touches a wall; a
few cars and maybe a bus drive in the lanes. Background: grass, asphalt with lane markings and zebra
crossings, sidewalk tiles and kerbs, tree pits, alley floors, the cable, floaters, haze and sky blobs.

Budgets: Gaussians in proportion to area x density (``D_*``, Gaussians per square metre relative to the
rest of the scene), thin objects 2.5-5 times as dense per area as cars (as trained scenes are: a pole needs
a few Gaussians across whatever its area). At N = 60,000 (seeds 0-11) a car gets 160-270 Gaussians (median
190; vans and pickups the most), a street lamp 65-100, a traffic light 60-135, a utility pole 120-160, a
sign 25-35, a bollard ~20, a tree 110-580, a building 400-4800; at N = 10^6 about 16.7 times more. The layout
does not grow with N (unlike ``city``): N sets how sparse the same objects are. Every curved patch has
``Material.max_aspect`` = MAX_ASPECT, so caps and discs drawn with one or two Gaussians stay blobs.

Cost: the layout is ~1,100 patches and ~90 instances whatever N is; planning the cameras takes ~0.5 s.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from qg_dist.cameras.generate import aerial_grid_cameras, street_cameras
from qg_dist.cameras.model import Camera
from qg_dist.synth import objects as ob
from qg_dist.synth.camera_plan import scenery
from qg_dist.synth.layout import InstanceSpec, Layout, Regime, join, ordinal, r1
from qg_dist.synth.nuisances import add_nuisances
from qg_dist.synth.palette import (AVENUE_NAMES, AWNING_COLORS, BENCH_COLORS, BOLLARD_COLORS, BUILDING_COLORS,
                                   CAR_COLORS, COLORS, LAMP_COLORS, STREET_NAMES, avenue_name)
from qg_dist.synth.primitives import Material, Patch, frame_from_axis, frustum, rect
from qg_dist.synth.visibility import visibility_matrix

LEN = 150.0  # main street length (buildings from x = 0 to LEN)
RH = 6.5  # half the main street's asphalt
CRH = 5.0  # half the avenue's asphalt
WALK = 4.0  # sidewalk width
KERB = 0.15  # sidewalk height above the road
FRONT = RH + WALK  # façade line |y|
YMAX = 45.0  # the avenue and the ground reach |y| = YMAX
XPAD = 30.0  # road and ground beyond the street's ends
LANE = 1.75  # |y| of a travel lane's centre line
ALLEY_DEPTH = 16.0  # alley floors reach this far behind the façade line
TREE_Y, LAMP_Y = RH + 1.3, RH + 0.45  # |y| of tree trunks and lamp poles on the sidewalk
LAMP_TO_TREE = TREE_Y - LAMP_Y

# Gaussians per square metre, relative (the budget of a patch is its area times this)
D_GROUND, D_ROAD, D_WALK, D_KERB = 0.15, 0.35, 0.35, 0.5
D_WALL, D_ROOF = 0.7, 0.4
D_CAR, D_BUS, D_BENCH = 1.8, 1.2, 3.0
D_FOLIAGE, D_TRUNK = 0.6, 3.0
D_THIN, D_SIGN, D_BOLLARD = 4.5, 6.0, 9.0
FOLIAGE_INTERIOR = 0.5  # crown volume Gaussians, share of the tree's surface budget
MAX_ASPECT = 2.0  # Material.max_aspect of every patch: caps and discs with 1-2 Gaussians are blobs, not needles

SIDES = {1: "north", -1: "south"}
STREET_TREES = ["oak", "maple", "birch", "cherry", "oak", "maple", "pine"]
CAR_KINDS = ["sedan", "sedan", "hatchback", "hatchback", "van", "pickup", "taxi"]
CAR_NOUNS = {"sedan": "sedan", "hatchback": "hatchback", "van": "van", "pickup": "pickup truck", "taxi": "taxi"}


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


def _lift(patches: list[Patch], dz: float) -> list[Patch]:
    """Move patches up by dz (objects on a sidewalk stand on its surface, not on the road's level)."""
    for p in patches:
        p.geom[2] += dz
    return patches


def _lift_box(bx, dz: float):
    c, s, yaw = bx
    return (c[0], c[1], c[2] + dz), s, yaw


def side_face_pieces(d: float, h: float, dn: float, hn: float) -> list[tuple[float, float, float, float]]:
    """What of a building's side wall [0, d] (depth from the façade) x [0, h] (height) a neighbour sharing
    the wall (depth dn, height hn, same façade line) leaves visible: [(d0, d1, z0, z1)], at most 2 pieces."""
    out = []
    if h > hn:
        out.append((0.0, min(d, dn), hn, h))
    if d > dn:
        out.append((dn, d, 0.0, h))
    return out


class _Street:
    def __init__(self, seed: int):
        self.rng = rng = np.random.default_rng(np.random.SeedSequence([seed, 0x57EE7]))
        self.main = f"{_pick(rng, STREET_NAMES)} Street"
        self.cross = avenue_name(int(rng.integers(len(AVENUE_NAMES))))
        self.xc = float(np.round(rng.uniform(62.0, 92.0)))
        self.L = Layout("street")
        self.groups: dict = {}  # (noun, side) -> [(x, spec)] for "the k-th ... from the west" texts
        self.buildings: dict[int, list[dict]] = {1: [], -1: []}
        self.alleys: list[tuple[float, float, int]] = []  # (x0, x1, side)
        self.sidewalk_items: dict[int, list[tuple[float, str]]] = {1: [], -1: []}  # (x, kind) for spacing

    # -- helpers ----------------------------------------------------------------------------------------
    def inst(self, category, attrs, cands, bx, patches, occluder=False, aliases=(), group=None) -> int:
        c, s, yaw = bx
        spec = InstanceSpec(category, attrs, list(cands), tuple(map(float, c)), tuple(map(float, s)), float(yaw),
                            occluder, tuple(aliases))
        lab = self.L.add(spec, patches)
        if occluder:
            self.L.occlude(lab, c, s, yaw)
        if group is not None:
            self.groups.setdefault(group, []).append((float(c[0]), spec))
        return lab

    def blocks(self) -> list[tuple[float, float]]:
        """The x ranges of the two building rows: west and east of the avenue (and its sidewalks)."""
        return [(0.0, self.xc - CRH - WALK), (self.xc + CRH + WALK, LEN)]

    def block_words(self, x: float) -> str:
        return f"{'west' if x < self.xc else 'east'} of {self.cross}"

    def corner(self, cx: int, s: int) -> str:
        return f"the {SIDES[s]}-{'east' if cx > 0 else 'west'} corner of {self.main} and {self.cross}"

    def free_at(self, s: int, x: float, clearance: float, tree_clearance: float = 0.0) -> bool:
        """No sidewalk object on side s within ``clearance`` of x, no tree within ``tree_clearance``."""
        return all(abs(x - x2) >= max(clearance, tree_clearance if kind == "tree" else 0.0)
                   for x2, kind in self.sidewalk_items[s])

    def spot_near(self, s: int, x: float, clearance: float, tree_clearance: float, lo: float, hi: float
                  ) -> float | None:
        """The free x closest to x in [lo, hi] (tried every 0.5 m out to 8 m), or None."""
        for k in range(33):
            xt = x + 0.5 * ((k + 1) // 2) * (1 if k % 2 else -1)
            if lo <= xt <= hi and self.free_at(s, xt, clearance, tree_clearance):
                return xt
        return None

    def building_at(self, s: int, x: float) -> dict | None:
        for b in self.buildings[s]:
            if b["x0"] <= x <= b["x1"]:
                return b
        return None

    # -- background -------------------------------------------------------------------------------------
    def ground(self):
        L, xc = self.L, self.xc
        lane = Material((0.2, 0.2, 0.21), noise=0.025, density=D_ROAD, pattern="lane")
        plain = Material((0.2, 0.2, 0.21), noise=0.025, density=D_ROAD)
        walk = Material((0.63, 0.61, 0.57), noise=0.03, density=D_WALK, pattern="tiles", pargs=(0.8,))
        kerb = Material((0.72, 0.71, 0.69), noise=0.03, density=D_KERB)
        segs = [(-XPAD, xc - CRH), (xc + CRH, LEN + XPAD)]
        for x0, x1 in segs:
            L.add(None, [rect((x0, -RH, 0.02), (x1 - x0, 0, 0), (0, 2 * RH, 0), lane)])
            for s in (1, -1):
                L.add(None, [rect((x0, RH if s > 0 else -FRONT, KERB), (x1 - x0, 0, 0), (0, WALK, 0), walk),
                             rect((x0, s * RH, 0.0), (x1 - x0, 0, 0), (0, 0, KERB), kerb),
                             rect((x0, s * FRONT, 0.0), (x1 - x0, 0, 0), (0, 0, KERB), kerb)])
        for s in (1, -1):  # the avenue: asphalt, sidewalks and kerbs beyond the main street's sidewalks
            y0 = RH if s > 0 else -YMAX
            L.add(None, [rect((xc + CRH, y0, 0.02), (0, YMAX - RH, 0), (-2 * CRH, 0, 0), lane)])
            for xa in (xc - CRH - WALK, xc + CRH):
                L.add(None, [rect((xa, FRONT if s > 0 else -YMAX, KERB), (WALK, 0, 0), (0, YMAX - FRONT, 0), walk)])
            for xk in (xc - CRH, xc + CRH):
                L.add(None, [rect((xk, y0, 0.0), (0, YMAX - RH, 0), (0, 0, KERB), kerb)])
        L.add(None, [rect((xc - CRH, -RH, 0.02), (2 * CRH, 0, 0), (0, 2 * RH, 0), plain)])

    # -- buildings --------------------------------------------------------------------------------------
    def plan_row(self, s: int, x0: float, x1: float) -> list[dict]:
        """Buildings of one row from x0 to x1: widths 7-17 m, each touching the previous one (same façade
        line) with probability 0.6, else after an alley of 2.8-5 m."""
        rng = self.rng
        row: list[dict] = []
        x = x0
        while x1 - x >= 6.0:
            w = float(rng.uniform(7.0, 17.0))
            if x1 - (x + w) < 6.0:  # no sliver at the end: the last building reaches the row's end
                w = x1 - x
            touch = bool(row) and x == row[-1]["x1"]
            tower = rng.random() < 0.15
            b = {"x0": x, "x1": x + w, "s": s,
                 "d": float(rng.uniform(9.0, 15.0)),
                 "h": float(rng.uniform(22.0, 30.0) if tower else rng.uniform(6.0, 18.0)),
                 "setback": row[-1]["setback"] if touch else (0.0 if rng.random() < 0.75 else
                                                              float(rng.uniform(0.6, 2.0))),
                 "color": _pick(rng, BUILDING_COLORS), "floor": float(rng.uniform(3.1, 3.7)),
                 "pitch": float(rng.uniform(2.3, 3.2)), "left": row[-1] if touch else None, "right": None,
                 "awning": _pick(rng, AWNING_COLORS) if rng.random() < 0.45 else None}
            if touch:
                row[-1]["right"] = b
            row.append(b)
            x += w
            if x1 - x >= 6.0 and rng.random() >= 0.6:
                gap = float(rng.uniform(2.8, 5.0))
                self.alleys.append((x, x + gap, s))
                x += gap
        return row

    def building(self, b: dict, corner: str | None):
        s, x0, x1, d, h = b["s"], b["x0"], b["x1"], b["d"], b["h"]
        rgb = COLORS[b["color"]]
        glass = (0.13, 0.17, 0.24)
        wall = Material(rgb, noise=0.03, density=D_WALL, pattern="windows", pargs=(b["floor"], b["pitch"], glass),
                        shine=0.15)
        blank = Material(rgb, noise=0.03, density=D_WALL)
        roof = Material(tuple(0.5 * np.asarray(rgb) + 0.5 * 0.38), noise=0.03, density=D_ROOF)
        yf = s * (FRONT + b["setback"])
        yb = s * (FRONT + b["setback"] + d)
        w = x1 - x0
        # façade: u along the street, v up; the back wall; the roof
        ps = [rect((x0, yf, 0.0), (w, 0, 0), (0, 0, h), wall), rect((x1, yb, 0.0), (-w, 0, 0), (0, 0, h), wall),
              rect((x0, min(yf, yb), h), (w, 0, 0), (0, d, 0), roof)]
        for xs, nb in ((x0, b["left"]), (x1, b["right"])):  # side walls: what a neighbour leaves visible
            if nb is None:
                ps.append(rect((xs, yf, 0.0), (0, yb - yf, 0), (0, 0, h), wall))
                continue
            for d0, d1, z0, z1 in side_face_pieces(d, h, nb["d"], nb["h"]):
                ps.append(rect((xs, yf + s * d0, z0), (0, s * (d1 - d0), 0), (0, 0, z1 - z0), blank))
        if b["awning"] and h < 19:  # shop awning over the sidewalk, sloping down towards the street
            wa = 0.6 * w
            xa = x0 + 0.2 * w
            m = ob.M(b["awning"], density=D_WALL * 2, noise=0.03, pattern="stripes", pargs=(0.5, (0.92, 0.92, 0.9)))
            ps += [rect((xa, yf, 3.3), (wa, 0, 0), (0, -s * 1.3, -0.45), m),
                   rect((xa, yf - s * 1.3, 2.85), (wa, 0, 0), (0, 0, -0.3), m)]
        noun = "building"
        hw = "low" if h < 9 else "tall" if h > 20 else ""
        side = SIDES[s]
        where = [f"on the {side} side of {self.main}", f"on the {side} side of {self.main} {self.block_words(x0)}"]
        cands = [f"{b['color']} {noun}", join(hw, b["color"], noun)] + [f"{b['color']} {noun} {w_}" for w_ in where]
        if corner:
            cands.append(f"{b['color']} {noun} at {corner}")
        attrs = {"color": b["color"], "height_m": r1(h), "floors": int(h // b["floor"]), "side": side,
                 "footprint_m": [r1(w), r1(d)],
                 "touching": [w_ for k, w_ in (("left", "west"), ("right", "east")) if b[k] is not None]}
        if b["awning"] and h < 19:
            attrs["awning"] = b["awning"]
        c = ((x0 + x1) / 2, (yf + yb) / 2, h / 2)
        lab = self.inst("building", attrs, cands, (c, (w, d, h), 0.0), ps, occluder=True, group=("building", s))
        self.L.add_interior(lab, "box", c, (w * 0.9, d * 0.9, h * 0.9), Material(rgb, noise=0.1, alpha=(0.1, 0.9)),
                            0.015)
        b["label"] = lab

    def buildings_and_alleys(self):
        for s in (1, -1):
            for k, (x0, x1) in enumerate(self.blocks()):
                row = self.plan_row(s, x0, x1)
                for n, b in enumerate(row):
                    at_avenue = (k == 0 and n == len(row) - 1) or (k == 1 and n == 0)
                    self.building(b, self.corner(1 if k == 0 else -1, s) if at_avenue else None)
                self.buildings[s] += row
        floor = Material((0.45, 0.44, 0.42), noise=0.04, density=D_ROAD)
        for x0, x1, s in self.alleys:
            y0 = FRONT if s > 0 else -FRONT - ALLEY_DEPTH
            self.L.add(None, [rect((x0, y0, 0.01), (x1 - x0, 0, 0), (0, ALLEY_DEPTH, 0), floor)])

    def grass(self):
        """Grass wherever there is no road, sidewalk or alley floor (none under them: at sparse N its flat
        Gaussians, ~1 m wide, would poke through a surface 2 cm above)."""
        grass = Material((0.4, 0.46, 0.3), noise=0.05, density=D_GROUND, pattern="grass")
        xc = self.xc
        for s in (1, -1):
            bands = [(FRONT, FRONT + ALLEY_DEPTH, [(a0, a1) for a0, a1, s2 in self.alleys if s2 == s]),
                     (FRONT + ALLEY_DEPTH, YMAX, [])]
            for y0, y1, holes in bands:
                cuts = sorted(holes + [(xc - CRH - WALK, xc + CRH + WALK)])
                x = -XPAD
                for a0, a1 in cuts + [(LEN + XPAD, LEN + XPAD)]:
                    if a0 > x:
                        yy = y0 if s > 0 else -y1
                        self.L.add(None, [rect((x, yy, 0.0), (a0 - x, 0, 0), (0, y1 - y0, 0), grass)])
                    x = max(x, a1)

    # -- sidewalk objects -------------------------------------------------------------------------------
    def place_tree(self, s: int, x: float) -> dict:
        rng = self.rng
        kind = _pick(rng, STREET_TREES)
        height = float(rng.uniform(6.0, 10.5))
        y = s * TREE_Y
        ps, bx, crown, foliage = ob.tree(x, y, kind, height, density=D_FOLIAGE,
                                         trunk_r=float(rng.uniform(0.1, 0.16)), trunk_density=D_TRUNK)
        _lift(ps, KERB)
        noun = ob.TREE_TYPES[kind][0]
        size = "tall" if height >= 9.0 else "small" if height < 7.0 else ""
        side = SIDES[s]
        where = [f"on the {side} side of {self.main}", f"on the {side} side of {self.main} {self.block_words(x)}"]
        cands = [noun, join(size, noun)] + [f"{noun} {w}" for w in where] + [f"{join(size, noun)} {where[-1]}"]
        attrs = {"type": kind, "color": ob.TREE_TYPES[kind][1], "height_m": r1(height), "side": side}
        lab = self.inst("tree", attrs, cands, _lift_box(bx, KERB), ps, group=("tree", s))
        (cc, cs) = crown
        cc = (cc[0], cc[1], cc[2] + KERB)
        self.L.occlude(lab, cc, (cs[0] * 0.85, cs[1] * 0.85, cs[2] * 0.85), 0.0)
        self.L.add_interior(lab, "ellipsoid", cc, cs, foliage, FOLIAGE_INTERIOR)
        pit = Material((0.3, 0.22, 0.15), noise=0.05, density=D_WALK * 2)
        self.L.add(None, [rect((x - 0.6, y - 0.6, KERB + 0.005), (1.2, 0, 0), (0, 1.2, 0), pit)])
        self.sidewalk_items[s].append((x, "tree"))
        return {"x": x, "noun": noun, "label": lab, "crown_r": crown[1][0] / 2}

    def place_lamp(self, s: int, x: float, tree: dict | None):
        rng = self.rng
        color = _pick(rng, LAMP_COLORS)
        h = float(rng.uniform(5.5, 7.5))
        ps, bx = ob.street_lamp(x, s * LAMP_Y, -s * math.pi / 2, color, h, density=D_THIN)
        _lift(ps, KERB)
        hw = "tall" if h > 7.0 else "short" if h < 6.0 else ""
        base = f"{color} street lamp"
        side = SIDES[s]
        where = [f"on the {side} side of {self.main}", f"on the {side} side of {self.main} {self.block_words(x)}"]
        cands = [base, join(hw, base)] + [f"{base} {w}" for w in where]
        attrs = {"color": color, "height_m": r1(h), "side": side}
        if tree is not None:
            cands.append(f"{base} next to the {tree['noun']} {where[0]}")
            attrs["touches"] = "tree crown"
        self.inst("street lamp", attrs, cands, _lift_box(bx, KERB), ps, group=("street lamp", s))
        self.sidewalk_items[s].append((x, "lamp"))

    def place_sign(self, s: int, x: float):
        kind = _pick(self.rng, list(ob.SIGN_TYPES))
        # facing the traffic on this side (right-hand traffic: westbound on the north half)
        ps, bx = ob.sign_post(x, s * (RH + 0.35), 0.0 if s > 0 else math.pi, kind, density=D_SIGN)
        _lift(ps, KERB)
        color = ob.SIGN_TYPES[kind][1]
        name = f"{color} {kind}" if kind in ("parking sign", "one-way sign") else kind
        side = SIDES[s]
        where = [f"on the {side} side of {self.main}", f"on the {side} side of {self.main} {self.block_words(x)}"]
        self.inst("sign", {"type": kind, "color": color, "side": side}, [name] + [f"{name} {w}" for w in where],
                  _lift_box(bx, KERB), ps, group=("sign", s))
        self.sidewalk_items[s].append((x, "sign"))

    def place_bench(self, s: int, b: dict):
        """Against the wall of building b (its back touching the façade), facing the street."""
        rng = self.rng
        color = _pick(rng, BENCH_COLORS)
        x = float(rng.uniform(b["x0"] + 1.5, b["x1"] - 1.5))
        ps, bx = ob.bench(x, s * (FRONT - 0.26), 0.0 if s > 0 else math.pi, color, density=D_BENCH)
        _lift(ps, KERB)
        base = f"{color} bench"
        self.inst("bench", {"color": color, "side": SIDES[s], "touches": "wall"},
                  [base, f"{base} on the {SIDES[s]} side of {self.main}",
                   f"{base} in front of the {b['color']} building"],
                  _lift_box(bx, KERB), ps, group=("bench", s))
        self.sidewalk_items[s].append((x, "bench"))

    def utility_poles(self, s: int):
        """Two or three wooden poles along one block, a cable between them (background)."""
        rng = self.rng
        x0, x1 = self.blocks()[int(rng.integers(2))]
        n = int(rng.integers(2, 4))
        xs = [x0 + 8.0 + k * (x1 - x0 - 16.0) / (n - 1) for k in range(n)]
        y = s * (FRONT - 1.0)  # the cross-arm (1.8 m) stops 10 cm short of the façade line
        tops = []
        for x in xs:  # clear of the crowns: a 9 m pole inside one is not clearly visible from anywhere
            x = self.spot_near(s, x, 1.5, 4.5, x0 + 1.0, x1 - 1.0)
            if x is None:
                continue
            h = float(rng.uniform(8.0, 9.5))
            ps, bx = ob.utility_pole(x, y, 0.0, h, density=D_THIN)
            _lift(ps, KERB)
            where = [f"on the {SIDES[s]} side of {self.main}", f"on the {SIDES[s]} side of {self.main} "
                                                               f"{self.block_words(x)}"]
            self.inst("pole", {"type": "utility pole", "material": "wood", "height_m": r1(h), "side": SIDES[s]},
                      ["wooden utility pole"] + [f"wooden utility pole {w}" for w in where], _lift_box(bx, KERB), ps,
                      group=("utility pole", s))
            self.sidewalk_items[s].append((x, "pole"))
            tops.append((x, h + KERB - 0.35))
        cable = Material((0.08, 0.08, 0.08), noise=0.02, density=6.0)
        for (xa, za), (xb, zb) in zip(tops[:-1], tops[1:]):
            for dy in (-0.75, 0.75):
                a = np.array([xa, y + dy, za])
                v = np.array([xb, y + dy, zb]) - a
                self.L.add(None, [frustum(a, frame_from_axis(v), 0.02, 0.02, 0.0, float(np.linalg.norm(v)), cable)])

    def sidewalk(self, s: int):
        """Trees every 13-19 m (kept with p = 0.8), lamps every 20-27 m (the first next to a tree, inside its
        crown), a sign post per block with p = 0.7, a bench against a wall."""
        rng = self.rng
        trees = []
        for x0, x1 in self.blocks():
            x = x0 + float(rng.uniform(3.0, 7.0))
            while x < x1 - 3.0:
                if rng.random() < 0.8:
                    trees.append(self.place_tree(s, x))
                x += float(rng.uniform(13.0, 19.0))
        first = True
        for x0, x1 in self.blocks():
            x = x0 + float(rng.uniform(2.0, 10.0))
            while x < x1 - 2.0:
                near = min(trees, key=lambda t: abs(t["x"] - x)) if trees else None
                tree = None
                if first and near is not None:  # snap next to the tree: the pole passes through its crown
                    reach = math.sqrt(max(near["crown_r"] ** 2 - LAMP_TO_TREE ** 2, 0.25))
                    off = float(rng.uniform(0.55, 0.85)) * reach * (1 if rng.random() < 0.5 else -1)
                    x, tree = near["x"] + off, near
                elif not self.free_at(s, x, 1.2):
                    x += 2.5
                self.place_lamp(s, x, tree)
                first = False
                x += float(rng.uniform(20.0, 27.0))
        for x0, x1 in self.blocks():
            if rng.random() < 0.7:
                for _ in range(20):
                    x = float(rng.uniform(x0 + 2.0, x1 - 2.0))
                    if self.free_at(s, x, 1.5):
                        self.place_sign(s, x)
                        break
        flush = [b for b in self.buildings[s] if b["setback"] == 0.0 and b["x1"] - b["x0"] > 5.0]
        if flush:
            self.place_bench(s, flush[int(rng.integers(len(flush)))])

    # -- intersection -----------------------------------------------------------------------------------
    def intersection(self):
        rng, xc = self.rng, self.xc
        corners = [(cx, s) for s in (1, -1) for cx in (1, -1)]
        picks = sorted(int(k) for k in rng.permutation(4)[: int(rng.integers(2, 5))])
        for k in picks:
            cx, s = corners[k]
            x, y = xc + cx * (CRH + 0.6), s * (RH + 0.6)
            color = _pick(rng, ["black", "yellow", "dark green", "grey"])
            if rng.random() < 0.5:  # on a mast arm over the main street's lanes
                arm = float(rng.uniform(4.0, 5.5))
                ps, bx = ob.mast_traffic_light(x, y, -s * math.pi / 2, color, arm, density=D_THIN)
                mount, noun = "mast arm", f"{color} traffic light on a mast arm"
            else:
                ps, bx = ob.traffic_light(x, y, math.atan2(-s, -cx), color, density=D_THIN)
                mount, noun = "post", f"{color} traffic light"
            _lift(ps, KERB)
            self.inst("traffic light", {"color": color, "mount": mount},
                      [f"{color} traffic light", noun, f"traffic light at {self.corner(cx, s)}",
                       f"{noun} at {self.corner(cx, s)}"], _lift_box(bx, KERB), ps)
        cx, s = corners[int(rng.integers(4))]
        color = _pick(rng, BOLLARD_COLORS)
        for k in range(3):  # a row along the avenue's kerb, from the main street outwards
            x, y = xc + cx * (CRH + 0.35), s * (FRONT + 1.0 + 1.5 * k)
            ps, bx = ob.bollard(x, y, color, density=D_BOLLARD)
            _lift(ps, KERB)
            where = self.corner(cx, s)
            self.inst("bollard", {"color": color, "row_position": k + 1},
                      ["bollard", f"{color} bollard", f"{color} bollard at {where}",
                       f"the {ordinal(k + 1)} bollard from {self.main} at {where}"], _lift_box(bx, KERB), ps)

    # -- cars -------------------------------------------------------------------------------------------
    def car(self, x, y, yaw, where: list[str], group=None, attrs=None, kinds=None):
        rng = self.rng
        kind = _pick(rng, kinds or CAR_KINDS)
        color = "yellow" if kind == "taxi" else _pick(rng, [c for c in CAR_COLORS if c != "yellow" or kind != "sedan"])
        ps, bx = ob.car(x, y, yaw, color, kind, density=D_CAR)
        noun = CAR_NOUNS[kind]
        c1 = "taxi" if kind == "taxi" else f"{color} car"
        c2 = "yellow taxi" if kind == "taxi" else f"{color} {noun}"
        cands = [c1, c2] + [f"{c2} {w}" for w in where]
        a = {"color": color, "type": kind, "length_m": r1(ob.CAR_TYPES[kind][0]), **(attrs or {})}
        aliases = [f"{color} car"] + (["yellow sedan"] if kind == "taxi" else [])
        lab = self.inst("car", a, cands, bx, ps, aliases=aliases, group=group)
        c, s, _ = bx
        self.L.add_interior(lab, "box", c, (s[0] * 0.8, s[1] * 0.8, s[2] * 0.6), ob.M(color), 0.02, yaw=yaw)
        return ob.CAR_TYPES[kind][0]

    def parked_cars(self, s: int):
        """Along each block's kerb, facing the traffic of that side: after each car either bumper to bumper
        (3 cm; p = 0.3, always after a block's first car), a short gap (0.5-2 m, p = 0.3) or an empty
        stretch (6-15 m)."""
        rng = self.rng
        xc = self.xc
        yaw = math.pi if s > 0 else 0.0
        for x0, x1 in [(3.0, xc - CRH - 5.0), (xc + CRH + 5.0, LEN - 3.0)]:
            x = x0 + float(rng.uniform(0.0, 5.0))
            first = True  # the first two cars of a block always stand bumper to bumper
            while True:
                kind = _pick(rng, CAR_KINDS)
                length, width = ob.CAR_TYPES[kind][0], ob.CAR_TYPES[kind][1]
                if x + length > x1:
                    break
                side = SIDES[s]
                where = [f"parked on the {side} side of {self.main}",
                         f"parked on the {side} side of {self.main} {self.block_words(x)}"]
                b = self.building_at(s, x + length / 2)
                if b is not None:
                    where.append(f"parked in front of the {b['color']} building on the {side} side of {self.main}")
                self.car(x + length / 2, s * (RH - 0.03 - width / 2), yaw, where, group=("parked car", s),
                         attrs={"parked": "kerb", "side": side}, kinds=[kind])
                r = rng.random()
                x += length + (0.03 if r < 0.3 or first else float(rng.uniform(0.5, 2.0)) if r < 0.6
                               else float(rng.uniform(6.0, 15.0)))
                first = False

    def alley_cars(self):
        """In up to two alleys wide enough: a car parked nose-in, its flank touching the west wall."""
        rng = self.rng
        n = 0
        for x0, x1, s in self.alleys:
            if n == 2 or x1 - x0 < 2.6 or rng.random() < 0.3:
                continue
            kind = _pick(rng, ["sedan", "hatchback"])
            length, width = ob.CAR_TYPES[kind][0], ob.CAR_TYPES[kind][1]
            left = self.building_at(s, x0 - 0.1)
            where = [f"parked in the alley on the {SIDES[s]} side of {self.main}"]
            if left is not None:
                where.append(f"parked in the alley next to the {left['color']} building")
            self.car(x0 + 0.03 + width / 2, s * (FRONT + 0.8 + length / 2), s * math.pi / 2, where,
                     attrs={"parked": "alley", "side": SIDES[s], "touches": "wall"}, kinds=[kind])
            n += 1

    def traffic(self):
        """One or two cars in each lane of the main street, maybe a bus, maybe a car on the avenue."""
        rng = self.rng
        taken: list[tuple[float, int]] = []
        bus = rng.random() < 0.5
        for lane in (1, -1):  # +1: the eastbound (south) lane
            for _ in range(int(rng.integers(1, 3))):
                x = float(rng.uniform(8.0, LEN - 8.0))
                if abs(x - self.xc) < CRH + 4 or any(abs(x - t) < 14.0 and ln == lane for t, ln in taken):
                    continue
                taken.append((x, lane))
                heading = "east" if lane == 1 else "west"
                yaw = 0.0 if lane == 1 else math.pi
                y = -lane * LANE
                where = [f"driving {heading} on {self.main}", f"driving {heading} on {self.main} "
                                                              f"{self.block_words(x)}"]
                if bus:
                    bus = False
                    color = _pick(rng, ["red", "yellow", "blue", "green", "white", "orange"])
                    ps, bx = ob.bus(x, y, yaw, color, density=D_BUS)
                    self.inst("bus", {"color": color, "heading": heading},
                              [f"{color} bus"] + [f"{color} bus {w}" for w in where], bx, ps, occluder=True)
                else:
                    self.car(x, y, yaw, where, attrs={"heading": heading})
        if rng.random() < 0.6:
            y = float(rng.uniform(16.0, 36.0)) * (1 if rng.random() < 0.5 else -1)
            self.car(self.xc + 2.5, y, math.pi / 2, [f"driving north on {self.cross}"], attrs={"heading": "north"})

    # -- texts, bounds ----------------------------------------------------------------------------------
    def ordinal_texts(self):
        """The most specific text of every grouped instance: its rank from the west along its side."""
        for (noun, s), items in self.groups.items():
            for k, (_, spec) in enumerate(sorted(items, key=lambda t: t[0])):
                spec.candidates.append(f"the {ordinal(k + 1)} {noun} from the west on the {SIDES[s]} side of "
                                       f"{self.main}")

    def build(self) -> Layout:
        self.ground()
        self.buildings_and_alleys()
        self.grass()
        for s in (1, -1):
            self.sidewalk(s)
        self.utility_poles(1 if self.rng.random() < 0.5 else -1)
        self.intersection()
        for s in (1, -1):
            self.parked_cars(s)
        self.alley_cars()
        self.traffic()
        self.ordinal_texts()
        L = self.L
        for p in L.patches:
            p.mat = dataclasses.replace(p.mat, max_aspect=MAX_ASPECT)
        top = max([c[2] + s[2] / 2 for c, s, _, _ in L.occluders] + [12.0])
        L.bounds_min = np.array([-XPAD, -YMAX, 0.0])
        L.bounds_max = np.array([LEN + XPAD, YMAX, top + 10.0])
        add_nuisances(L, np.array([-XPAD + 10, -YMAX + 10, 0.0]), np.array([LEN + XPAD - 10, YMAX - 10, 0.0]),
                      outdoor=True)
        L.meta.update(xc=self.xc, main=self.main, cross=self.cross, alleys=list(self.alleys))
        return L


def street_layout(n: int, seed: int) -> Layout:
    """The street of ``seed`` (``n`` does not change it: see the module docstring)."""
    return _Street(seed).build()


def street_camera_pool(L: Layout, width: int, height: int) -> list[Camera]:
    """Candidate views: driving along both lanes and walking along both sidewalks (looking ahead and back,
    turned to alternate sides), looking across the street at the other side from each sidewalk, along the
    avenue, elevated views along and across the street (9-18 m up), oblique aerial views (42 m up, above the
    tallest roofs), and views into every alley; none looking out of the scene (``looks_into_scene``), none
    that clearly sees no instance."""
    xc = L.meta["xc"]
    lo, hi = np.array([-XPAD, -YMAX, 0.0]), np.array([LEN + XPAD, YMAX, 1.0])
    kw = dict(width=width, height=height)
    cams: list[Camera] = []
    drive = [np.array([[-6.0, y, 0.0], [LEN + 6.0, y, 0.0]]) for y in (LANE, -LANE)]
    cams += street_cameras(lo, hi, paths=drive, spacing=7.0, eye_height=2.2, look_down_deg=6.0, side_deg=22.0,
                           name_prefix="drive", **kw)
    walk = [np.array([[0.0, s * (RH + 2.6), 0.0], [LEN, s * (RH + 2.6), 0.0]]) for s in (1, -1)]
    cams += street_cameras(lo, hi, paths=walk, spacing=8.0, eye_height=1.8, look_down_deg=8.0, side_deg=14.0,
                           name_prefix="walk", **kw)
    avenue = [np.array([[xc + dx, -YMAX + 4.0, 0.0], [xc + dx, YMAX - 4.0, 0.0]]) for dx in (2.0, -2.0)]
    cams += street_cameras(lo, hi, paths=avenue, spacing=9.0, eye_height=2.0, look_down_deg=6.0, side_deg=20.0,
                           name_prefix="avenue", **kw)
    k = 0
    for s in (1, -1):  # across: from this side's sidewalk at the other side, straight and turned 35 degrees
        for m, x in enumerate(np.arange(3.0, LEN, 6.0)):
            turn = (0.0, 35.0, -35.0)[m % 3]
            eye = np.array([x, s * (RH + 3.2), 1.8])
            tgt = np.array([x + math.tan(math.radians(turn)) * (FRONT + RH + 3.2), -s * FRONT, 2.5])
            cams.append(Camera.look_at(f"across_{k:04d}", eye, tgt, fov_x_deg=70.0, **kw))
            k += 1
    k = 0
    for z, pitch in ((9.0, 28.0), (18.0, 40.0)):  # elevated, along the street
        for x in np.arange(0.0, LEN + 1.0, 12.0):
            for d in (1.0, -1.0):
                eye = np.array([x, 0.0, z])
                cams.append(Camera.look_at(f"elevated_{k:04d}", eye, eye + [d, 0.0, -math.tan(math.radians(pitch))],
                                           fov_x_deg=70.0, **kw))
                k += 1
    for s in (1, -1):  # elevated, across the street at this side
        for x in np.arange(6.0, LEN, 12.0):
            eye = np.array([x, -s * (RH - 1.0), 12.0])
            cams.append(Camera.look_at(f"elevated_{k:04d}", eye, (x, s * (FRONT - 2.0), 1.0), fov_x_deg=70.0, **kw))
            k += 1
    cams += aerial_grid_cameras(np.array([0.0, -FRONT, 0.0]), np.array([LEN, FRONT, 1.0]), nx=5, ny=1,
                                altitude=42.0, pitch_deg=45.0, name_prefix="aerial", **kw)
    for k, (x0, x1, s) in enumerate(L.meta["alleys"]):  # into each alley, from across the street and above
        xm = (x0 + x1) / 2
        tgt = (xm, s * (FRONT + 3.5), 1.0)
        cams.append(Camera.look_at(f"alley_{2 * k:04d}", (xm, -s * (RH + 2.0), 2.2), tgt, fov_x_deg=60.0, **kw))
        cams.append(Camera.look_at(f"alley_{2 * k + 1:04d}", (xm, -s * 2.0, 9.0), tgt, fov_x_deg=60.0, **kw))
    cams = [c for c in cams if looks_into_scene(c)]
    sees = visibility_matrix(cams, scenery(L)).any(axis=1)  # the planner's filler views must show something
    return [c for c, v in zip(cams, sees) if v]


def looks_into_scene(cam: Camera, ahead: float = 25.0, margin: float = 5.0) -> bool:
    """Does the optical axis, followed ``ahead`` metres over the ground (or to where it meets the ground,
    if sooner), stay ``margin`` inside the ground's rectangle? Views out of the scene (the avenue's ends
    looking outwards) see nothing but the background: never candidates."""
    eye, f = cam.center, np.asarray(cam.R, np.float64)[2]
    t = ahead / max(math.hypot(f[0], f[1]), 1e-9)
    if f[2] < 0:
        t = min(t, eye[2] / -f[2])
    p = eye + t * f
    return bool(-XPAD + margin <= p[0] <= LEN + XPAD - margin and abs(p[1]) <= YMAX - margin)


REGIME = Regime(layout=street_layout, camera_pool=street_camera_pool, size=(640, 480), cameras=lambda L: 72)
