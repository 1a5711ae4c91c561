"""A city of blocks on a street grid, growing in area with N (about one block per 250k Gaussians).

Streets run east-west (y = j * PITCH, named "1st Street", "2nd Street", ...), avenues north-south
(x = i * PITCH, "Oak Avenue", "Maple Avenue", ...). Each block has a sidewalk ring and 2 x 2 lots at the
corners of one street and one avenue; a lot holds a building (some are towers), a park (fountain, trees,
benches, lamp), a plaza (kiosk, statue, benches) or a parking lot. Sidewalks carry trees, street lamps and
hydrants; roads carry cars and buses; intersections traffic lights. Background: ground, asphalt with lane
markings and zebra crossings, sidewalks and curbs, overhead cables, floaters, haze and sky blobs.
"""

from __future__ import annotations

import math

import numpy as np

from qg_dist.cameras.generate import aerial_grid_cameras, street_cameras
from qg_dist.cameras.model import Camera
from qg_dist.synth import objects as ob
from qg_dist.synth.layout import InstanceSpec, Layout, Regime, join, ordinal, r1
from qg_dist.synth.nuisances import add_nuisances
from qg_dist.synth.palette import (BENCH_COLORS, BUILDING_COLORS, CAR_COLORS, COLORS, KIOSK_COLORS, LAMP_COLORS,
                                   TOWER_COLORS, avenue_name)
from qg_dist.synth.primitives import Material, cylinder, frame_from_axis, frustum, rect

PITCH = 84.0  # street to street
ROAD_HALF = 6.0  # half the asphalt width
WALK = 4.0  # sidewalk width
LOT = 32.0
INNER = ROAD_HALF + WALK  # lots start this far from a road centre line
GAUSSIANS_PER_BLOCK = 250_000


def grid_for(n: int) -> tuple[int, int]:
    """Blocks (nx, ny) for a budget of n Gaussians."""
    nb = max(1, int(round(n / GAUSSIANS_PER_BLOCK)))
    nx = max(1, int(round(math.sqrt(nb))))
    ny = max(1, -(-nb // nx))
    return nx, ny


def street_name(j: int) -> str:
    return f"{ordinal(j + 1)} Street"


def _pick(rng, seq):
    return seq[int(rng.integers(len(seq)))]


class _City:
    def __init__(self, n: int, seed: int):
        self.rng = np.random.default_rng(np.random.SeedSequence([seed, 0xC17]))
        self.nx, self.ny = grid_for(n)
        self.L = Layout("city")
        self.parks = 0

    # -- helpers ----------------------------------------------------------------------------------------
    def inst(self, category, attrs, cands, bx, patches, occluder=False, aliases=()) -> int:
        (c, s, yaw) = bx
        spec = InstanceSpec(category, attrs, cands, tuple(map(float, c)), tuple(map(float, s)), float(yaw), occluder,
                            tuple(aliases))
        lab = self.L.add(spec, patches)
        if occluder:
            self.L.occlude(lab, c, s, yaw)
        return lab

    # -- background -------------------------------------------------------------------------------------
    def ground(self):
        L, P, nx, ny = self.L, PITCH, self.nx, self.ny
        m = 40.0
        L.add(None, [rect((-m, -m, 0.0), (nx * P + 2 * m, 0, 0), (0, ny * P + 2 * m, 0),
                          Material((0.42, 0.45, 0.36), noise=0.05, density=0.2, pattern="grass"))])
        asphalt = Material((0.2, 0.2, 0.21), noise=0.025, density=0.45, pattern="lane")
        plain = Material((0.2, 0.2, 0.21), noise=0.025, density=0.45)
        for j in range(ny + 1):  # streets (along x)
            for i in range(nx):
                x0, x1 = i * P + ROAD_HALF, (i + 1) * P - ROAD_HALF
                L.add(None, [rect((x0, j * P - ROAD_HALF, 0.02), (x1 - x0, 0, 0), (0, 2 * ROAD_HALF, 0), asphalt)])
        for i in range(nx + 1):  # avenues (along y)
            for j in range(ny):
                y0, y1 = j * P + ROAD_HALF, (j + 1) * P - ROAD_HALF
                L.add(None, [rect((i * P + ROAD_HALF, y0, 0.02), (0, y1 - y0, 0), (-2 * ROAD_HALF, 0, 0), asphalt)])
        for i in range(nx + 1):
            for j in range(ny + 1):
                L.add(None, [rect((i * P - ROAD_HALF, j * P - ROAD_HALF, 0.02), (2 * ROAD_HALF, 0, 0),
                                  (0, 2 * ROAD_HALF, 0), plain)])
        walk = Material((0.62, 0.61, 0.58), noise=0.03, density=0.45, pattern="tiles", pargs=(1.0,))
        curb = Material((0.7, 0.7, 0.68), noise=0.03, density=0.6)
        z = 0.15
        for i in range(nx):
            for j in range(ny):
                a, b = i * P + ROAD_HALF, (i + 1) * P - ROAD_HALF
                c, d = j * P + ROAD_HALF, (j + 1) * P - ROAD_HALF
                w = WALK
                L.add(None, [
                    rect((a, c, z), (b - a, 0, 0), (0, w, 0), walk),
                    rect((a, d - w, z), (b - a, 0, 0), (0, w, 0), walk),
                    rect((a, c + w, z), (w, 0, 0), (0, d - c - 2 * w, 0), walk),
                    rect((b - w, c + w, z), (w, 0, 0), (0, d - c - 2 * w, 0), walk),
                    rect((a, c, 0.0), (b - a, 0, 0), (0, 0, z), curb),
                    rect((a, d, 0.0), (b - a, 0, 0), (0, 0, z), curb),
                    rect((a, c, 0.0), (0, d - c, 0), (0, 0, z), curb),
                    rect((b, c, 0.0), (0, d - c, 0), (0, 0, z), curb),
                ])
        # overhead cables along some streets: thin background structures
        cable = Material((0.08, 0.08, 0.08), noise=0.02, density=6.0)
        for j in range(ny + 1):
            for i in range(nx):
                if self.rng.random() < 0.35:
                    y = j * P + (ROAD_HALF + 0.6) * (1 if self.rng.random() < 0.5 else -1)
                    L.add(None, [frustum((i * P + 8, y, 7.6), frame_from_axis((1, 0, 0)), 0.025, 0.025, 0.0,
                                         P - 16, cable)])

    # -- lots -------------------------------------------------------------------------------------------
    def lot_types(self) -> dict:
        lots = [(i, j, a, b) for j in range(self.ny) for i in range(self.nx) for a in (0, 1) for b in (0, 1)]
        r = self.rng.random(len(lots))
        types = {}
        for k, lot in enumerate(lots):
            types[lot] = ("building" if r[k] < 0.68 else "park" if r[k] < 0.82 else "plaza" if r[k] < 0.92
                          else "parking")
        for need in ("park", "plaza"):  # small cities still get one of each
            if need not in types.values():
                cand = [lot for lot, t in types.items() if t == "building"]
                if len(cand) > 1:
                    types[cand[int(self.rng.integers(len(cand)))]] = need
        return types

    def addr(self, lot) -> str:
        """Which corner of which intersection the lot is at (4 lots share an intersection)."""
        i, j, a, b = lot
        corner = ("south" if b else "north") + "-" + ("west" if a else "east")
        return f"the {corner} corner of {street_name(j + b)} and {avenue_name(i + a)}"

    def lot_origin(self, lot):
        i, j, a, b = lot
        return i * PITCH + INNER + a * LOT, j * PITCH + INNER + b * LOT

    def building(self, lot):
        rng = self.rng
        x0, y0 = self.lot_origin(lot)
        tower = rng.random() < 0.18
        if tower:
            w, d = rng.uniform(15, 21, 2)
            h = float(rng.uniform(55, 120))
            color = _pick(rng, TOWER_COLORS)
            glass = (0.3, 0.42, 0.55)
            pat = (3.6, 2.0, glass)
        else:
            w, d = rng.uniform(16, 28, 2)
            h = float(rng.uniform(8, 38))
            color = _pick(rng, BUILDING_COLORS)
            pat = (3.5, 3.0, (0.13, 0.17, 0.24))
        cx = x0 + LOT / 2 + rng.uniform(-1, 1) * (LOT - w) / 2 * 0.8
        cy = y0 + LOT / 2 + rng.uniform(-1, 1) * (LOT - d) / 2 * 0.8
        rgb = COLORS[color]
        wall = Material(rgb, noise=0.03, density=0.8, pattern="windows", pargs=pat, shine=0.5 if tower else 0.15)
        roof = Material(tuple(0.5 * np.asarray(rgb) + 0.5 * 0.38), noise=0.03, density=0.5)
        faces = {"+x": wall, "-x": wall, "+y": wall, "-y": wall, "+z": roof}
        parts = []
        boxes = []
        if tower and rng.random() < 0.6:
            h1 = h * float(rng.uniform(0.45, 0.7))
            parts += ob.box((cx, cy, h1 / 2), (w, d, h1), 0.0, faces, faces="+x-x+y-y+z")
            parts += ob.box((cx, cy, h1 + (h - h1) / 2), (0.7 * w, 0.7 * d, h - h1), 0.0, faces, faces="+x-x+y-y+z")
            boxes += [((cx, cy, h1 / 2), (w, d, h1)), ((cx, cy, h1 + (h - h1) / 2), (0.7 * w, 0.7 * d, h - h1))]
        else:
            parts += ob.box((cx, cy, h / 2), (w, d, h), 0.0, faces, faces="+x-x+y-y+z")
            boxes.append(((cx, cy, h / 2), (w, d, h)))
        if tower and rng.random() < 0.5:  # antenna: a thin structure
            parts += cylinder((cx, cy, h), 0.15, 9.0, Material((0.6, 0.6, 0.62), density=8.0), caps="top")
        elif not tower:  # rooftop unit
            parts += ob.box((cx + w / 5, cy - d / 6, h + 0.8), (3.0, 2.2, 1.6), 0.0,
                            Material((0.55, 0.56, 0.57), density=1.5), faces="+x-x+y-y+z")
        noun = "tower" if tower else "building"
        if tower:
            hw = "very tall" if h >= 90 else ""
        else:
            hw = "low" if h < 14 else "tall" if h > 28 else "mid-rise"
        a = self.addr(lot)
        cands = [f"{color} {noun}", join(hw, color, noun), f"{color} {noun} at {a}"]
        attrs = {"color": color, "height_m": r1(h), "floors": int(h // (pat[0])), "type": noun, "address": a,
                 "footprint_m": [r1(w), r1(d)]}
        lab = self.inst("building", attrs, cands, ((cx, cy, h / 2), (w, d, h), 0.0), parts)
        for c, s in boxes:
            self.L.occlude(lab, c, s, 0.0)
        self.L.add_interior(lab, "box", (cx, cy, h / 2), (w * 0.9, d * 0.9, h * 0.9),
                            Material(rgb, noise=0.1, alpha=(0.1, 0.9)), 0.015)

    def lot_ground(self, lot, mat):
        x0, y0 = self.lot_origin(lot)
        self.L.add(None, [rect((x0 + 0.3, y0 + 0.3, 0.06), (LOT - 0.6, 0, 0), (0, LOT - 0.6, 0), mat)])

    def place_tree(self, x, y, where: list[str], kind=None, height=None):
        rng = self.rng
        kind = kind or _pick(rng, list(ob.TREE_TYPES))
        height = height or float(rng.uniform(5.5, 13.0))
        ps, bx, crown, foliage = ob.tree(x, y, kind, height)
        noun = ob.TREE_TYPES[kind][0]
        size = "tall" if height >= 11 else "small" if height < 7 else ""
        cands = [noun, join(size, noun)] + [f"{noun} {w}" for w in where] + [f"{join(size, noun)} {where[-1]}"]
        attrs = {"type": kind, "color": ob.TREE_TYPES[kind][1], "height_m": r1(height)}
        lab = self.inst("tree", attrs, cands, bx, ps)
        cc, cs = crown
        self.L.occlude(lab, cc, (cs[0] * 0.85, cs[1] * 0.85, cs[2] * 0.85), 0.0)
        self.L.add_interior(lab, "ellipsoid", cc, cs, foliage, 0.6)

    def place_lamp(self, x, y, yaw, where: list[str], color=None):
        rng = self.rng
        color = color or _pick(rng, LAMP_COLORS)
        h = float(rng.uniform(5.5, 8.5))
        ps, bx = ob.street_lamp(x, y, yaw, color, h)
        hw = "tall" if h > 7.5 else "short" if h < 6.3 else ""
        base = f"{color} street lamp"
        cands = [base, join(hw, base)] + [f"{base} {w}" for w in where] + [f"{join(hw, base)} {where[-1]}"]
        self.inst("street lamp", {"color": color, "height_m": r1(h)}, cands, bx, ps)

    def place_bench(self, x, y, yaw, where: list[str]):
        color = _pick(self.rng, BENCH_COLORS)
        ps, bx = ob.bench(x, y, yaw, color)
        base = f"{color} bench"
        self.inst("bench", {"color": color}, [base] + [f"{base} {w}" for w in where], bx, ps)

    def park(self, lot, unique_fountain: bool):
        rng = self.rng
        x0, y0 = self.lot_origin(lot)
        cx, cy = x0 + LOT / 2, y0 + LOT / 2
        a = self.addr(lot)
        self.lot_ground(lot, Material((0.25, 0.5, 0.17), noise=0.06, density=0.45, pattern="grass"))
        stone = _pick(rng, ["white", "sand", "grey", "beige"])
        ps, bx = ob.fountain(cx, cy, stone)
        self.inst("fountain", {"color": stone, "address": a},
                  ["fountain", f"{stone} fountain", f"fountain in the park at {a}"], bx, ps)
        near = ["near the fountain"] if unique_fountain else []
        where_park = f"in the park at {a}"
        corners = [(-1, -1, "south-west"), (1, -1, "south-east"), (-1, 1, "north-west"), (1, 1, "north-east")]
        picks = rng.permutation(4)[: int(rng.integers(1, 3))]
        for k in picks:
            sx, sy, cname = corners[k]
            self.place_tree(cx + sx * 10.5, cy + sy * 10.5, near + [where_park, f"in the {cname} corner of the park at {a}"])
        nb = int(rng.integers(1, 3))
        phase = rng.uniform(0, 2 * math.pi)
        sides = ["east", "north", "west", "south"]
        for dx, dy, ang in ob.radial(nb, 5.6, phase):
            side = sides[int(((math.atan2(dy, dx) + math.pi / 4) % (2 * math.pi)) // (math.pi / 2))]
            self.place_bench(cx + dx, cy + dy, ang + math.pi / 2,
                             near + [where_park, f"on the {side} side of the park at {a}"])
        if rng.random() < 0.5:
            self.place_lamp(cx + 12.5, cy - 2.0, math.pi, near + [where_park])

    def plaza(self, lot):
        rng = self.rng
        x0, y0 = self.lot_origin(lot)
        cx, cy = x0 + LOT / 2, y0 + LOT / 2
        a = self.addr(lot)
        self.lot_ground(lot, Material((0.74, 0.68, 0.56), noise=0.03, density=0.45, pattern="tiles", pargs=(1.5,)))
        color = _pick(rng, KIOSK_COLORS)
        ps, bx = ob.kiosk(cx - 7, cy + 6, float(rng.choice([0.0, math.pi / 2, math.pi])), color)
        self.inst("kiosk", {"color": color, "address": a}, [f"{color} kiosk", f"{color} kiosk at {a}"], bx, ps,
                  occluder=True)
        if rng.random() < 0.7:
            mat = _pick(rng, list(ob.STATUE_MATERIALS))
            ps, bx = ob.statue(cx + 5, cy - 4, float(rng.uniform(0, 2 * math.pi)), mat)
            self.inst("statue", {"material": mat, "address": a}, [f"{mat} statue", f"{mat} statue at {a}"], bx, ps)
        self.place_bench(cx + 6, cy + 8, 0.0, [f"in the plaza at {a}"])

    def parking(self, lot):
        rng = self.rng
        x0, y0 = self.lot_origin(lot)
        a = self.addr(lot)
        self.lot_ground(lot, Material((0.23, 0.23, 0.24), noise=0.03, density=0.45, pattern="parking"))
        slots = [(x0 + 1.0 + 2.7 * (k + 0.5), y0 + 2.8, math.pi / 2, "south", k) for k in range(11)] + \
                [(x0 + 1.0 + 2.7 * (k + 0.5), y0 + LOT - 2.8, -math.pi / 2, "north", k) for k in range(11)]
        for s in rng.permutation(len(slots))[: int(rng.integers(2, 4))]:
            x, y, yaw, row, k = slots[s]
            self.place_car(x, y, yaw + (math.pi if rng.random() < 0.3 else 0.0),
                           [f"in the parking lot at {a}", f"in the {row} row of the parking lot at {a}",
                            f"in the {ordinal(k + 1)} space from the west in the {row} row of the parking lot at {a}"],
                           kinds=["sedan", "hatchback", "sedan", "pickup"])

    # -- street furniture and traffic -------------------------------------------------------------------
    def place_car(self, x, y, yaw, where: list[str], kinds=None):
        rng = self.rng
        kind = _pick(rng, kinds or ["sedan", "sedan", "hatchback", "hatchback", "van", "pickup", "taxi"])
        # yellow is kept for taxis among sedans: "yellow sedan" would also describe a taxi
        color = "yellow" if kind == "taxi" else _pick(rng, [c for c in CAR_COLORS if c != "yellow" or kind != "sedan"])
        ps, bx = ob.car(x, y, yaw, color, kind)
        noun = {"sedan": "sedan", "hatchback": "hatchback", "van": "van", "pickup": "pickup truck",
                "taxi": "taxi"}[kind]
        c1 = "taxi" if kind == "taxi" else f"{color} car"
        c2 = "yellow taxi" if kind == "taxi" else f"{color} {noun}"
        cands = [c1, c2] + [f"{c2}{w}" if w[0] == "," else f"{c2} {w}" for w in where]
        attrs = {"color": color, "type": kind, "length_m": r1(ob.CAR_TYPES[kind][0])}
        lab = self.inst("car", attrs, cands, bx, ps, aliases=[f"{color} car"] + (["yellow sedan"] if kind == "taxi" else []))
        c, s, _ = bx
        self.L.add_interior(lab, "box", c, (s[0] * 0.8, s[1] * 0.8, s[2] * 0.6), Material(ob.rgbof(color)), 0.02,
                            yaw=yaw)

    def roads(self):
        """Vehicles on every road segment, then traffic lights at the intersections."""
        self.road_traffic()
        self.traffic_lights()

    def road_traffic(self):
        """Per road segment 0 or 1 car (p = 3/5), a bus on the middle segment (and on 4% of the others);
        vehicles in one lane keep 14 m apart (right-hand traffic)."""
        rng, P = self.rng, PITCH
        segs = []  # (street?, index, along-range start, fixed coordinate, name, cross names)
        for j in range(self.ny + 1):
            for i in range(self.nx):
                segs.append(("x", j * P, i * P, street_name(j), (avenue_name(i), avenue_name(i + 1))))
        for i in range(self.nx + 1):
            for j in range(self.ny):
                segs.append(("y", i * P, j * P, avenue_name(i), (street_name(j), street_name(j + 1))))
        bus_done = False
        for k, (ax, fixed, start, name, cross) in enumerate(segs):
            n_cars = int(rng.choice([0, 0, 1, 1, 1]))
            want_bus = (not bus_done and k == len(segs) // 2) or rng.random() < 0.04
            taken = []
            for _ in range(n_cars + (1 if want_bus else 0)):
                lane = 1 if rng.random() < 0.5 else -1
                s = float(rng.uniform(14, P - 14))
                if any(abs(s - t) < 14 and ln == lane for t, ln in taken):
                    continue
                taken.append((s, lane))
            for s, lane in taken:
                off = -3.0 * lane  # right-hand traffic
                if ax == "x":
                    x, y, yaw = start + s, fixed + off, 0.0 if lane == 1 else math.pi
                else:
                    x, y, yaw = fixed - off, start + s, math.pi / 2 if lane == 1 else -math.pi / 2
                near = cross[0] if s < P / 2 else cross[1]
                heading = ("east" if lane == 1 else "west") if ax == "x" else ("north" if lane == 1 else "south")
                ahead = sorted(t for t, ln in taken if ln == lane)
                rank = ahead.index(s) if lane == 1 else len(ahead) - 1 - ahead.index(s)
                frm = cross[0] if lane == 1 else cross[1]
                where = [f"on {name}", f"on {name} near {near}", f"heading {heading} on {name} near {near}",
                         f", the {ordinal(rank + 1)} vehicle heading {heading} on {name} after {frm}"]
                if want_bus:
                    want_bus = False
                    bus_done = True
                    color = _pick(rng, ["red", "yellow", "blue", "green", "white", "orange"])
                    ps, bx = ob.bus(x, y, yaw, color)
                    self.inst("bus", {"color": color, "street": name}, [f"{color} bus"] +
                              [f"{color} bus{w}" if w[0] == "," else f"{color} bus {w}" for w in where], bx, ps,
                              occluder=True)
                else:
                    self.place_car(x, y, yaw, where)

    def traffic_lights(self):
        """At a third of the intersections, on one corner, facing the intersection."""
        rng, P = self.rng, PITCH
        for i in range(self.nx + 1):
            for j in range(self.ny + 1):
                if rng.random() < 0.33:
                    sx, sy = (1 if rng.random() < 0.5 else -1), (1 if rng.random() < 0.5 else -1)
                    x, y = i * P + sx * (ROAD_HALF + 1.0), j * P + sy * (ROAD_HALF + 1.0)
                    yaw = math.atan2(-sy, -sx)
                    color = _pick(rng, ["black", "yellow", "dark green", "grey"])
                    ps, bx = ob.traffic_light(x, y, yaw, color)
                    self.inst("traffic light", {"color": color},
                              [f"{color} traffic light",
                               f"{color} traffic light at {street_name(j)} and {avenue_name(i)}"], bx, ps)

    def sidewalks(self):
        rng, P = self.rng, PITCH
        for j in range(self.ny):
            for i in range(self.nx):
                x0, y0 = i * P, j * P
                sides = [  # (point(s), inward-to-road yaw, street, cross names, side of the street)
                    (lambda s: (x0 + s, y0 + ROAD_HALF + 2.0), -math.pi / 2, street_name(j),
                     (avenue_name(i), avenue_name(i + 1)), "north"),
                    (lambda s: (x0 + s, y0 + P - ROAD_HALF - 2.0), math.pi / 2, street_name(j + 1),
                     (avenue_name(i), avenue_name(i + 1)), "south"),
                    (lambda s: (x0 + ROAD_HALF + 2.0, y0 + s), math.pi, avenue_name(i),
                     (street_name(j), street_name(j + 1)), "east"),
                    (lambda s: (x0 + P - ROAD_HALF - 2.0, y0 + s), 0.0, avenue_name(i + 1),
                     (street_name(j), street_name(j + 1)), "west"),
                ]
                for pt, yaw, name, cross, side in sides:
                    slots = list(rng.permutation(7))
                    n_t = int(rng.choice([0, 0, 0, 1, 1]))
                    n_l = int(rng.random() < 0.3)
                    n_h = int(rng.random() < 0.07)
                    items = []
                    for kind in ["tree"] * n_t + ["lamp"] * n_l + ["hydrant"] * n_h:
                        s = 14.0 + 9.3 * slots.pop()
                        if kind == "tree":
                            key = _pick(rng, list(ob.TREE_TYPES))
                        elif kind == "lamp":
                            key = _pick(rng, LAMP_COLORS)
                        else:
                            key = _pick(rng, ["red", "yellow", "orange", "lime green"])
                        items.append((kind, key, s))
                    for kind, key, s in items:
                        x, y = pt(s)
                        end = 0 if s < P / 2 else 1
                        near = cross[end]
                        d = s if end == 0 else P - s
                        rank = sum(1 for k2, key2, s2 in items if (k2, key2) == (kind, key)
                                   and (0 if s2 < P / 2 else 1) == end and (s2 if end == 0 else P - s2) < d)
                        where = [f"on {name}", f"on {name} near {near}", f"on the {side} side of {name} near {near}",
                                 f"{['closest', 'second closest', 'third closest'][min(rank, 2)]} to {near} "
                                 f"on the {side} side of {name} between {cross[0]} and {cross[1]}"]
                        if kind == "tree":
                            self.place_tree(x, y, where, kind=key)
                        elif kind == "lamp":
                            dx, dy = math.cos(yaw), math.sin(yaw)
                            self.place_lamp(x + 1.3 * dx, y + 1.3 * dy, yaw, where, color=key)
                        else:
                            ps, bx = ob.hydrant(x + 1.2 * math.cos(yaw), y + 1.2 * math.sin(yaw), key)
                            base = f"{key} fire hydrant"
                            self.inst("fire hydrant", {"color": key}, [base] + [f"{base} {w}" for w in where],
                                      bx, ps)

    def build(self) -> Layout:
        self.ground()
        types = self.lot_types()
        n_parks = sum(1 for t in types.values() if t == "park")
        for lot, t in types.items():
            if t == "building":
                self.lot_ground(lot, Material((0.56, 0.55, 0.52), noise=0.03, density=0.4))
                self.building(lot)
            elif t == "park":
                self.park(lot, n_parks == 1)
            elif t == "plaza":
                self.plaza(lot)
            else:
                self.parking(lot)
        self.sidewalks()
        self.roads()
        L = self.L
        ext = np.array([self.nx * PITCH, self.ny * PITCH])
        top = max([s[2] + c[2] - s[2] / 2 for c, s, _, _ in L.occluders] + [20.0])
        L.bounds_min = np.array([-40.0, -40.0, 0.0])
        L.bounds_max = np.array([ext[0] + 40.0, ext[1] + 40.0, top + 10.0])
        add_nuisances(L, np.array([-20.0, -20.0, 0.0]), np.array([ext[0] + 20, ext[1] + 20, 0.0]), outdoor=True)
        L.meta.update(nx=self.nx, ny=self.ny, pitch=PITCH, lots=types)
        return L


def city_layout(n: int, seed: int) -> Layout:
    return _City(n, seed).build()


def city_camera_pool(L: Layout, width: int, height: int) -> list[Camera]:
    """Candidate views: oblique aerial views of every block from 4 headings at 2 altitudes, street-level
    views along every road segment, and views into every park and plaza."""
    nx, ny, P = L.meta["nx"], L.meta["ny"], L.meta["pitch"]
    lo, hi = np.array([0.0, 0.0, 0.0]), np.array([nx * P, ny * P, 1.0])
    cams: list[Camera] = []
    cams += aerial_grid_cameras(lo, hi, nx=nx, ny=ny, width=width, height=height, altitude=38.0, pitch_deg=38.0,
                                name_prefix="aerial_low")
    cams += aerial_grid_cameras(lo - [P / 2, P / 2, 0], hi + [P / 2, P / 2, 0], nx=nx + 1, ny=ny + 1, width=width,
                                height=height, altitude=30.0, pitch_deg=35.0, heading_offset_deg=0.0,
                                name_prefix="aerial_low")
    cams += aerial_grid_cameras(lo, hi, nx=nx, ny=ny, width=width, height=height, altitude=85.0, pitch_deg=52.0,
                                heading_offset_deg=0.0, name_prefix="aerial_high")
    paths = []
    for j in range(ny + 1):
        for i in range(nx):
            paths.append(np.array([[i * P + 4, j * P - 1.5, 0.0], [(i + 1) * P - 4, j * P - 1.5, 0.0]]))
    for i in range(nx + 1):
        for j in range(ny):
            paths.append(np.array([[i * P + 1.5, j * P + 4, 0.0], [i * P + 1.5, (j + 1) * P - 4, 0.0]]))
    cams += street_cameras(lo, hi, width=width, height=height, paths=paths, spacing=P / 2.2, eye_height=2.6,
                           look_down_deg=7.0, side_deg=28.0, name_prefix="street")
    walks = []  # pedestrians on each block's sidewalk ring
    for j in range(ny):
        for i in range(nx):
            a, b = i * P + ROAD_HALF + 1.0, (i + 1) * P - ROAD_HALF - 1.0
            c, d = j * P + ROAD_HALF + 1.0, (j + 1) * P - ROAD_HALF - 1.0
            walks += [np.array([[a, c, 0], [b, c, 0]]), np.array([[b, c, 0], [b, d, 0]]),
                      np.array([[b, d, 0], [a, d, 0]]), np.array([[a, d, 0], [a, c, 0]])]
    cams += street_cameras(lo, hi, width=width, height=height, paths=walks, spacing=P / 2.0, eye_height=1.7,
                           look_down_deg=8.0, side_deg=12.0, name_prefix="walk")
    k = 0
    for lot, t in L.meta["lots"].items():
        if t not in ("park", "plaza"):
            continue
        i, j, a, b = lot
        cx, cy = i * P + INNER + a * LOT + LOT / 2, j * P + INNER + b * LOT + LOT / 2
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            eye = (cx + sx * 15.5, cy + sy * 15.5, 3.5)
            cams.append(Camera.look_at(f"lot_{k:04d}", eye, (cx, cy, 0.8), width=width, height=height,
                                       fov_x_deg=70.0))
            k += 1
    return cams


def city_cameras(L: Layout) -> int:
    """Default view count: 16 + 12 per block."""
    return 16 + 12 * L.meta["nx"] * L.meta["ny"]


REGIME = Regime(layout=city_layout, camera_pool=city_camera_pool, size=(960, 540), cameras=city_cameras)
