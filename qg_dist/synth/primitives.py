"""Surface patches and the samplers that cover them with flat oriented Gaussians, like a trained 3DGS scene.

A *patch* is one parametric surface (rectangle, frustum/disc/cylinder/cone, ellipsoid) or volume (box,
ellipsoid, free cloud) with a material and an instance label. Every surface parametrisation used here is
*area-uniform* in (u, v) in [0, 1]^2, so a jittered grid of n cells in (u, v) puts n Gaussians at an even
spacing on the surface; each Gaussian's two in-plane axes follow the local tangents d/du and d/dv, sized
``spread`` times the local cell size (0.6 gives about two layers of overlap, so the surface renders opaque),
and its third axis, along the normal, is ``flat`` times smaller.

A patch can be split along u into equal-area strips (``urange``) so that one huge surface is generated in
bounded pieces; each (patch, strip) is drawn from its own random stream, so the result does not depend on
how the caller batches the work.

Shapes: positions/tangents ``[n, 3]`` float64; everything per-Gaussian is a flat array of length n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from qg_dist.scene.model import SH_C0

RECT, FRUSTUM, ELLIPSOID, VOLBOX, VOLELL, CLOUD = range(6)
SURFACE_KINDS = (RECT, FRUSTUM, ELLIPSOID)
SH_C1 = 0.4886025119029199


@dataclass(frozen=True)
class Material:
    """How a patch looks. Colours are linear RGB in [0, 1] (the rendered DC colour)."""

    rgb: tuple  # base colour
    noise: float = 0.03  # per-Gaussian colour standard deviation
    pattern: str = ""  # procedural texture: see ``apply_pattern``
    pargs: tuple = ()  # pattern arguments
    shine: float = 0.0  # strength of the view-dependent (SH degree >= 1) term, 0..1
    alpha: tuple = (0.82, 0.995)  # opacity range of most Gaussians
    low_alpha: float = 0.08  # share of Gaussians with a lower opacity (as in trained scenes)
    flat: float = 0.06  # normal-axis sigma / in-plane sigma
    spread: float = 0.6  # in-plane sigma / cell size
    density: float = 1.0  # Gaussians per square metre, relative to the scene's base density
    max_aspect: float = 0.0  # curved patches, if > 0: most a Gaussian may be longer than wide (area kept). A
    # disc or cap with 1-2 Gaussians has one ring of cells as long as its circumference: needles without it


@dataclass
class Patch:
    kind: int
    geom: np.ndarray  # float64 parameters, layout per kind (see the constructors)
    mat: Material
    label: int = -1  # index into the layout's instance list, -1 background
    weight: float = 0.0  # share of the Gaussian budget (area * density for surfaces)
    urange: tuple = (0.0, 1.0)
    tag: int = 0  # seeds the pattern hash (e.g. which windows are lit)
    extra: dict = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------------------
# frames
# ---------------------------------------------------------------------------------------------------------

def rot_z(yaw: float) -> np.ndarray:  # [3, 3] local -> world, rotation about +z
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def frame_from_axis(axis) -> np.ndarray:
    """[3, 3] rotation whose third column is ``axis`` (local z -> axis)."""
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, a)
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    return np.stack([x, y, a], axis=1)


# ---------------------------------------------------------------------------------------------------------
# constructors (geometry layout documented here)
# ---------------------------------------------------------------------------------------------------------

def rect(origin, U, V, mat: Material, label: int = -1, tag: int = 0) -> Patch:
    """Rectangle origin + u U + v V. U and V must be orthogonal. geom = [origin, U, V] (9)."""
    U, V = np.asarray(U, np.float64), np.asarray(V, np.float64)
    lu, lv = np.linalg.norm(U), np.linalg.norm(V)
    if lu > 0 and lv > 0 and abs(U @ V) > 1e-6 * lu * lv:
        raise ValueError("rect edges must be orthogonal")
    g = np.concatenate([np.asarray(origin, np.float64), U, V])
    return Patch(RECT, g, mat, label, lu * lv * mat.density, tag=tag)


def frustum(center, R, r0: float, r1: float, z0: float, z1: float, mat: Material, label: int = -1,
            theta=(0.0, 2 * math.pi), tag: int = 0) -> Patch:
    """Surface of revolution about local z, linear from (r0, z0) to (r1, z1): cylinder (r0 = r1), cone
    (r1 = 0), disc/annulus (z0 = z1). geom = [center, R (row-major 9), r0, r1, z0, z1, th0, th1] (18)."""
    L = math.hypot(r1 - r0, z1 - z0)
    area = (theta[1] - theta[0]) * 0.5 * (r0 + r1) * L
    g = np.concatenate([np.asarray(center, np.float64), np.asarray(R, np.float64).ravel(),
                        [r0, r1, z0, z1, theta[0], theta[1]]])
    return Patch(FRUSTUM, g, mat, label, area * mat.density, tag=tag)


def _ellipsoid_area(a: float, b: float, c: float) -> float:
    p = 1.6075  # Knud Thomsen's approximation, within ~1%
    return 4 * math.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3.0) ** (1.0 / p)


def ellipsoid(center, radii, R, mat: Material, label: int = -1, zrange=(-1.0, 1.0), tag: int = 0) -> Patch:
    """Ellipsoid surface (local radii a, b, c about local axes), cut to unit-sphere z in ``zrange``.
    geom = [center, R (9), a, b, c, zlo, zhi] (17)."""
    a, b, c = (float(r) for r in radii)
    area = _ellipsoid_area(a, b, c) * (zrange[1] - zrange[0]) / 2.0
    g = np.concatenate([np.asarray(center, np.float64), np.asarray(R, np.float64).ravel(),
                        [a, b, c, zrange[0], zrange[1]]])
    return Patch(ELLIPSOID, g, mat, label, area * mat.density, tag=tag)


def volume_box(center, size, yaw: float, mat: Material, weight: float, label: int = -1) -> Patch:
    """Gaussians scattered inside a box (object interiors). geom = [center, size, yaw] (7)."""
    g = np.concatenate([np.asarray(center, np.float64), np.asarray(size, np.float64), [yaw]])
    return Patch(VOLBOX, g, mat, label, weight)


def volume_ellipsoid(center, radii, mat: Material, weight: float, label: int = -1) -> Patch:
    """Gaussians scattered inside an axis-aligned ellipsoid (tree crowns, interiors). geom = [center, radii]."""
    g = np.concatenate([np.asarray(center, np.float64), np.asarray(radii, np.float64)])
    return Patch(VOLELL, g, mat, label, weight)


def cloud(bmin, bmax, mat: Material, weight: float, size_range=(0.05, 0.5)) -> Patch:
    """Free Gaussians in a box (floaters, haze), random orientation, log-uniform size.
    geom = [bmin, bmax, smin, smax] (8)."""
    g = np.concatenate([np.asarray(bmin, np.float64), np.asarray(bmax, np.float64), list(size_range)])
    return Patch(CLOUD, g, mat, -1, weight)


def box(center, size, yaw: float, mat, label: int = -1, faces: str = "+x-x+y-y+z-z", tag: int = 0
        ) -> list[Patch]:
    """Up to six rectangles of a box (centre, full size, yaw about z). ``mat`` is one Material or a dict
    face -> Material ("+x", ..., "-z"). Side faces run u horizontally and v upwards from the bottom edge,
    so facade patterns (windows) get metric (along, up) coordinates."""
    c = np.asarray(center, np.float64)
    sx, sy, sz = (float(s) for s in size)
    R = rot_z(yaw)
    ax, ay, az = R[:, 0], R[:, 1], R[:, 2]
    h = 0.5
    spec = {
        "+x": (c + ax * sx * h - ay * sy * h - az * sz * h, ay * sy, az * sz),
        "-x": (c - ax * sx * h + ay * sy * h - az * sz * h, -ay * sy, az * sz),
        "+y": (c + ay * sy * h + ax * sx * h - az * sz * h, -ax * sx, az * sz),
        "-y": (c - ay * sy * h - ax * sx * h - az * sz * h, ax * sx, az * sz),
        "+z": (c + az * sz * h - ax * sx * h - ay * sy * h, ax * sx, ay * sy),
        "-z": (c - az * sz * h - ax * sx * h + ay * sy * h, ax * sx, -ay * sy),
    }
    out = []
    for k in ("+x", "-x", "+y", "-y", "+z", "-z"):
        if k in faces:
            m = mat[k] if isinstance(mat, dict) else mat
            o, U, V = spec[k]
            out.append(rect(o, U, V, m, label, tag=tag))
    return out


def cylinder(base, radius: float, height: float, mat: Material, label: int = -1, axis=(0, 0, 1),
             caps: str = "top", cap_mat: Material | None = None, tag: int = 0) -> list[Patch]:
    """Closed (or open) cylinder standing on ``base`` along ``axis``: side plus optional caps."""
    R = frame_from_axis(axis)
    out = [frustum(base, R, radius, radius, 0.0, height, mat, label, tag=tag)]
    cm = cap_mat or mat
    if "top" in caps:
        out.append(frustum(base, R, 0.0, radius, height, height, cm, label, tag=tag))
    if "bottom" in caps:
        out.append(frustum(base, R, 0.0, radius, 0.0, 0.0, cm, label, tag=tag))
    return out


def sphere(center, radius: float, mat: Material, label: int = -1, tag: int = 0) -> Patch:
    return ellipsoid(center, (radius, radius, radius), np.eye(3), mat, label, tag=tag)


def patch_extent(p: Patch) -> tuple[np.ndarray, np.ndarray]:
    """Conservative axis-aligned bounds [3], [3] of a patch."""
    g = p.geom
    if p.kind == RECT:
        o, U, V = g[0:3], g[3:6], g[6:9]
        pts = np.stack([o, o + U, o + V, o + U + V])
    elif p.kind == FRUSTUM:
        c, R = g[0:3], g[3:12].reshape(3, 3)
        r = max(g[12], g[13])
        pts = np.array([[sx * r, sy * r, z] for sx in (-1, 1) for sy in (-1, 1) for z in (g[14], g[15])])
        pts = c + pts @ R.T
    elif p.kind == ELLIPSOID:
        c, R, rad = g[0:3], g[3:12].reshape(3, 3), g[12:15]
        pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * rad
        pts = c + pts @ R.T
    elif p.kind == VOLBOX:
        c, s = g[0:3], g[3:6]
        r = np.linalg.norm(s[:2]) / 2
        return c - [r, r, s[2] / 2], c + [r, r, s[2] / 2]
    elif p.kind == VOLELL:
        return g[0:3] - g[3:6], g[0:3] + g[3:6]
    else:
        return g[0:3].copy(), g[3:6].copy()
    return pts.min(axis=0), pts.max(axis=0)


def split_patch(p: Patch, k: int) -> list[Patch]:
    """k equal-area strips along u (all parametrisations are area-uniform in u)."""
    u0, u1 = p.urange
    edges = np.linspace(u0, u1, k + 1)
    return [Patch(p.kind, p.geom, p.mat, p.label, p.weight / k, (float(edges[i]), float(edges[i + 1])),
                  p.tag, p.extra) for i in range(k)]


# ---------------------------------------------------------------------------------------------------------
# sampling
# ---------------------------------------------------------------------------------------------------------

def _grid(n: int, lu: float, lv: float, rng: np.random.Generator):
    """Jittered grid of n cells in [0,1]^2, cells about square in metric units (lu x lv)."""
    nu = max(1, int(round(math.sqrt(n * max(lu, 1e-9) / max(lv, 1e-9)))))
    nu = min(nu, n)
    nv = -(-n // nu)
    cells = nu * nv
    pick = np.sort(rng.choice(cells, size=n, replace=False)) if cells > n else np.arange(n)
    iu, iv = pick % nu, pick // nu
    ju = rng.random(n)
    jv = rng.random(n)
    return (iu + ju) / nu, (iv + jv) / nv, nu, nv


def _clamp_cells(du: np.ndarray, dv: np.ndarray, cell: float, max_aspect: float):
    lo, hi = 0.3 * cell, 3.5 * cell
    du, dv = np.clip(du, lo, hi), np.clip(dv, lo, hi)
    if max_aspect > 0:  # same area, aspect ratio within [1 / max_aspect, max_aspect]
        g = np.sqrt(du * dv)
        r = np.sqrt(np.clip(du / dv, 1.0 / max_aspect, max_aspect))
        du, dv = g * r, g / r
    return du, dv


def _sample_rect(p: Patch, n: int, rng):
    g = p.geom
    o, U, V = g[0:3], g[3:6], g[6:9]
    u0, u1 = p.urange
    lu, lv = np.linalg.norm(U), np.linalg.norm(V)
    a, b, nu, nv = _grid(n, lu * (u1 - u0), lv, rng)
    u = u0 + a * (u1 - u0)
    pos = o + u[:, None] * U + b[:, None] * V
    tu = np.broadcast_to(U / lu, (n, 3))
    tv = np.broadcast_to(V / lv, (n, 3))
    du = np.full(n, lu * (u1 - u0) / nu)
    dv = np.full(n, lv / nv)
    return pos, tu, tv, du, dv, u * lu, b * lv, lu, lv


def _sample_frustum(p: Patch, n: int, rng):
    g = p.geom
    c, R = g[0:3], g[3:12].reshape(3, 3)
    r0, r1, z0, z1, th0, th1 = g[12:18]
    u0, u1 = p.urange
    t0, t1 = th0 + u0 * (th1 - th0), th0 + u1 * (th1 - th0)
    L = math.hypot(r1 - r0, z1 - z0)
    rm = 0.5 * (r0 + r1)
    a, b, nu, nv = _grid(n, (t1 - t0) * max(rm, 1e-6), max(L, 1e-9), rng)
    th = t0 + a * (t1 - t0)
    if abs(r1 - r0) > 1e-9:  # area-uniform: r^2 linear in v
        r = np.sqrt(r0 * r0 + b * (r1 * r1 - r0 * r0))
        t = (r - r0) / (r1 - r0)
    else:
        r = np.full(n, r0)
        t = b
    z = z0 + t * (z1 - z0)
    ct, st = np.cos(th), np.sin(th)
    local = np.stack([r * ct, r * st, z], axis=1)
    pos = c + local @ R.T
    tu = np.stack([-st, ct, np.zeros(n)], axis=1) @ R.T
    sl = np.array([r1 - r0, z1 - z0]) / max(L, 1e-12)
    tv = np.stack([sl[0] * ct, sl[0] * st, np.full(n, sl[1])], axis=1) @ R.T
    cell = (t1 - t0) * rm * L / (nu * nv)
    du = r * (t1 - t0) / nu
    dv = cell / np.maximum(du, 1e-12)
    du, dv = _clamp_cells(du, dv, math.sqrt(max(cell, 1e-18)), p.mat.max_aspect)
    return pos, tu, tv, du, dv, (th - th0) * max(rm, 1e-6), t * L, (th1 - th0) * rm, L


def _sample_ellipsoid(p: Patch, n: int, rng):
    g = p.geom
    c, R, (ea, eb, ec), (zlo, zhi) = g[0:3], g[3:12].reshape(3, 3), g[12:15], g[15:17]
    u0, u1 = p.urange
    f0, f1 = 2 * math.pi * u0, 2 * math.pi * u1
    rmean = (ea + eb + ec) / 3.0
    arc = (math.acos(max(-1.0, min(1.0, zlo))) - math.acos(max(-1.0, min(1.0, zhi)))) * rmean
    a, b, nu, nv = _grid(n, (f1 - f0) * rmean * 0.8, max(arc, 1e-9), rng)
    phi = f0 + a * (f1 - f0)
    z = zlo + b * (zhi - zlo)
    rho = np.sqrt(np.clip(1.0 - z * z, 1e-8, 1.0))
    cp, sp = np.cos(phi), np.sin(phi)
    local = np.stack([ea * rho * cp, eb * rho * sp, ec * z], axis=1)
    pos = c + local @ R.T
    dphi = np.stack([-ea * rho * sp, eb * rho * cp, np.zeros(n)], axis=1)
    dz = np.stack([-ea * z / rho * cp, -eb * z / rho * sp, np.full(n, ec)], axis=1)
    lphi = np.linalg.norm(dphi, axis=1)
    tu = dphi / np.maximum(lphi, 1e-12)[:, None]
    dz_o = dz - (dz * tu).sum(1, keepdims=True) * tu
    lz = np.linalg.norm(dz_o, axis=1)
    tv = dz_o / np.maximum(lz, 1e-12)[:, None]
    tu, tv = tu @ R.T, tv @ R.T
    area = _ellipsoid_area(ea, eb, ec) * (zhi - zlo) / 2 * (u1 - u0)
    cell = area / (nu * nv)
    du = lphi * (f1 - f0) / nu
    dv = np.linalg.norm(dz, axis=1) * (zhi - zlo) / nv
    du, dv = _clamp_cells(du, dv, math.sqrt(max(cell, 1e-18)), p.mat.max_aspect)
    return pos, tu, tv, du, dv, phi * rmean, (z - zlo) * rmean, 2 * math.pi * rmean, (zhi - zlo) * rmean


def quat_from_matrix(M: np.ndarray) -> np.ndarray:
    """[n, 3, 3] proper rotations -> [n, 4] unit quaternions w x y z (Shepperd's method, vectorised)."""
    m = M
    n = m.shape[0]
    q = np.empty((n, 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    d = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    k = np.argmax(d, axis=1)
    # case w largest
    s = np.sqrt(np.maximum(1.0 + tr, 1e-12)) * 2
    i = k == 0
    q[i, 0] = 0.25 * s[i]
    q[i, 1] = (m[i, 2, 1] - m[i, 1, 2]) / s[i]
    q[i, 2] = (m[i, 0, 2] - m[i, 2, 0]) / s[i]
    q[i, 3] = (m[i, 1, 0] - m[i, 0, 1]) / s[i]
    s = np.sqrt(np.maximum(1.0 + m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2], 1e-12)) * 2
    i = k == 1
    q[i, 0] = (m[i, 2, 1] - m[i, 1, 2]) / s[i]
    q[i, 1] = 0.25 * s[i]
    q[i, 2] = (m[i, 0, 1] + m[i, 1, 0]) / s[i]
    q[i, 3] = (m[i, 0, 2] + m[i, 2, 0]) / s[i]
    s = np.sqrt(np.maximum(1.0 + m[:, 1, 1] - m[:, 0, 0] - m[:, 2, 2], 1e-12)) * 2
    i = k == 2
    q[i, 0] = (m[i, 0, 2] - m[i, 2, 0]) / s[i]
    q[i, 1] = (m[i, 0, 1] + m[i, 1, 0]) / s[i]
    q[i, 2] = 0.25 * s[i]
    q[i, 3] = (m[i, 1, 2] + m[i, 2, 1]) / s[i]
    s = np.sqrt(np.maximum(1.0 + m[:, 2, 2] - m[:, 0, 0] - m[:, 1, 1], 1e-12)) * 2
    i = k == 3
    q[i, 0] = (m[i, 1, 0] - m[i, 0, 1]) / s[i]
    q[i, 1] = (m[i, 0, 2] + m[i, 2, 0]) / s[i]
    q[i, 2] = (m[i, 1, 2] + m[i, 2, 1]) / s[i]
    q[i, 3] = 0.25 * s[i]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q


def matrix_from_quat(q: np.ndarray) -> np.ndarray:
    """[n, 4] w x y z (any norm) -> [n, 3, 3], as the reference rasterizer builds it."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], 1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], 1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], 1),
    ], axis=1)


def _hash01(a: np.ndarray, b: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer pair (vectorised)."""
    h = (a.astype(np.int64) * 73856093) ^ (b.astype(np.int64) * 19349663) ^ (int(seed) * 83492791 & 0x7FFFFFFF)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float64) / 65536.0


def apply_pattern(mat: Material, rgb: np.ndarray, su: np.ndarray, sv: np.ndarray, Lu: float, Lv: float,
                  tag: int) -> np.ndarray:
    """Procedural textures in metric patch coordinates (su along u, sv along v, metres)."""
    pat, a = mat.pattern, mat.pargs
    if not pat:
        return rgb
    if pat == "windows":  # facade: a[0] floor height, a[1] window pitch, a[2] glass rgb
        fh, pitch, glass = a[0], a[1], np.asarray(a[2])
        fu, fv = np.floor(su / pitch), np.floor(sv / fh)
        ru, rv = su / pitch - fu, sv / fh - fv
        win = (ru > 0.18) & (ru < 0.82) & (rv > 0.28) & (rv < 0.82) & (sv < Lv - 0.9) & (su > 0.6) & (su < Lu - 0.6)
        lit = _hash01(fu, fv, tag) < 0.07
        col = np.where(lit[:, None], np.array([0.92, 0.82, 0.52]), glass)
        rgb = np.where(win[:, None], col, rgb)
        band = (rv < 0.06) & (sv > 1.0)  # floor slabs
        return np.where(band[:, None], rgb * 0.82, rgb)
    if pat == "lane":  # road along u, width Lv: dashed centre, edge lines, zebra crossings at both ends
        white = np.array([0.9, 0.9, 0.88])
        centre = (np.abs(sv - Lv / 2) < 0.09) & ((su % 9.0) < 4.0) & (su > 4.5) & (su < Lu - 4.5)
        edge = ((np.abs(sv - 0.5) < 0.07) | (np.abs(sv - (Lv - 0.5)) < 0.07)) & (su > 4.5) & (su < Lu - 4.5)
        zebra = ((su < 3.5) | (su > Lu - 3.5)) & ((su < 0.5) | (su > 1.0)) & ((su < Lu - 1.0) | (su > Lu - 0.5)) \
            & ((sv % 1.2) < 0.6) & (sv > 0.8) & (sv < Lv - 0.8)
        m = centre | edge | zebra
        return np.where(m[:, None], white, rgb)
    if pat == "parking":
        white = np.array([0.88, 0.88, 0.86])
        m = ((su % 2.7) < 0.09) & ((sv < 5.5) | (sv > Lv - 5.5))
        return np.where(m[:, None], white, rgb)
    if pat == "planks":  # floor boards across v, width a[0]
        w = a[0]
        k = np.floor(sv / w)
        tint = 0.85 + 0.3 * _hash01(k, np.floor(su / 1.3 + 7 * _hash01(k, k, 3)), tag)
        gap = (sv / w - k) < 0.04
        rgb = rgb * tint[:, None]
        return np.where(gap[:, None], rgb * 0.6, rgb)
    if pat == "tiles":  # paving, square size a[0]
        s = a[0]
        chk = ((np.floor(su / s) + np.floor(sv / s)) % 2) == 0
        return rgb * np.where(chk, 1.06, 0.94)[:, None]
    if pat == "band":  # horizontal band [a[0], a[1]) in sv with colour a[2]
        m = (sv >= a[0]) & (sv < a[1])
        return np.where(m[:, None], np.asarray(a[2]), rgb)
    if pat == "stripes":  # stripes across u, period a[0], colour a[1]
        m = (su % a[0]) < a[0] / 2
        return np.where(m[:, None], np.asarray(a[1]), rgb)
    if pat == "grass":
        low = 0.06 * np.sin(su * 0.31 + tag) * np.sin(sv * 0.23 + 1.7 * tag)
        return rgb * (1.0 + low)[:, None]
    if pat == "foliage":  # leaf shadows
        return rgb * (0.7 + 0.45 * _hash01(np.floor(su / 0.4), np.floor(sv / 0.4), tag))[:, None]
    raise ValueError(f"unknown pattern {pat!r}")


def _logit(a: np.ndarray) -> np.ndarray:
    return np.log(a / (1.0 - a))


def _alphas(mat: Material, n: int, rng) -> np.ndarray:
    lo, hi = mat.alpha
    a = lo + (hi - lo) * rng.random(n) ** 0.5
    low = rng.random(n) < mat.low_alpha
    a = np.where(low, 0.08 + (lo - 0.08) * rng.random(n), a)
    return np.clip(a, 0.004, 0.996)


def _colours(mat: Material, rgb: np.ndarray, rng) -> np.ndarray:
    n = rgb.shape[0]
    bright = 1.0 + mat.noise * 1.5 * rng.standard_normal(n)
    out = rgb * bright[:, None] + mat.noise * rng.standard_normal((n, 3))
    return np.clip(out, 0.005, 0.995)


def _random_quats(n: int, rng) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def sample_patch(p: Patch, n: int, rng: np.random.Generator) -> dict:
    """n Gaussians for one patch: dict of pos [n,3], log_scale [n,3], quat [n,4] (unit), rgb [n,3],
    alpha [n], normal [n,3] (zeros for volumes/clouds), shine (float)."""
    mat = p.mat
    if p.kind in SURFACE_KINDS:
        sampler = {RECT: _sample_rect, FRUSTUM: _sample_frustum, ELLIPSOID: _sample_ellipsoid}[p.kind]
        pos, tu, tv, du, dv, su, sv, Lu, Lv = sampler(p, n, rng)
        nrm = np.cross(tu, tv)
        jit = np.exp(0.15 * rng.standard_normal((n, 2)))
        s_u = mat.spread * du * jit[:, 0]
        s_v = mat.spread * dv * jit[:, 1]
        s_n = np.maximum(mat.flat * np.minimum(s_u, s_v) * np.exp(np.clip(0.3 * rng.standard_normal(n), -1, 1)), 1e-5)
        pos = pos + nrm * (0.5 * s_n * rng.standard_normal(n))[:, None]
        M = np.stack([tu, tv, nrm], axis=2)  # columns: axes of the Gaussian
        quat = quat_from_matrix(M)
        log_scale = np.log(np.stack([s_u, s_v, s_n], axis=1))
        base = np.broadcast_to(np.asarray(mat.rgb, np.float64), (n, 3))
        rgb = apply_pattern(mat, base, su, sv, Lu, Lv, p.tag)
        rgb = _colours(mat, np.asarray(rgb, np.float64), rng)
        alpha = _alphas(mat, n, rng)
        return dict(pos=pos, log_scale=log_scale, quat=quat, rgb=rgb, alpha=alpha, normal=nrm, shine=mat.shine)
    g = p.geom
    if p.kind == VOLBOX:
        c, size, yaw = g[0:3], g[3:6], g[6]
        local = (rng.random((n, 3)) - 0.5) * size
        pos = c + local @ rot_z(yaw).T
        vol = float(np.prod(size))
    elif p.kind == VOLELL:
        c, rad = g[0:3], g[3:6]
        d = rng.standard_normal((n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        pos = c + d * (rng.random(n) ** (1 / 3))[:, None] * rad
        vol = 4 / 3 * math.pi * float(np.prod(rad))
    if p.kind in (VOLBOX, VOLELL):
        # spacing-sized blobs, but never so big that they poke far out of the volume (small N)
        sp = min((vol / max(n, 1)) ** (1 / 3) * 0.55, 0.1 * float(np.min(g[3:6]) * (1 if p.kind == VOLBOX else 2)))
        s = sp * np.exp(np.clip(0.35 * rng.standard_normal((n, 3)), -1, 1))
        s[:, 2] = np.maximum(s[:, 2] * mat.flat * 3, 1e-5)  # interiors: flattened blobs
        alpha = _alphas(mat, n, rng)
        rgb = _colours(mat, np.broadcast_to(np.asarray(mat.rgb, np.float64) * 0.8, (n, 3)), rng)
        return dict(pos=pos, log_scale=np.log(s), quat=_random_quats(n, rng), rgb=rgb, alpha=alpha,
                    normal=np.zeros((n, 3)), shine=0.0)
    # CLOUD
    bmin, bmax, smin, smax = g[0:3], g[3:6], g[6], g[7]
    pos = bmin + rng.random((n, 3)) * (bmax - bmin)
    base = np.exp(np.log(smin) + rng.random(n) * (np.log(smax) - np.log(smin)))
    s = base[:, None] * np.exp(0.5 * rng.standard_normal((n, 3)))
    lo, hi = mat.alpha
    alpha = lo + (hi - lo) * rng.random(n)
    rgb = _colours(mat, np.broadcast_to(np.asarray(mat.rgb, np.float64), (n, 3)), rng)
    return dict(pos=pos, log_scale=np.log(s), quat=_random_quats(n, rng), rgb=rgb, alpha=alpha,
                normal=np.zeros((n, 3)), shine=0.0)


def to_sh(rgb: np.ndarray, normal: np.ndarray, shine: float, sh_degree: int, rng) -> np.ndarray:
    """[n, (d+1)^2, 3] SH coefficients: DC from the colour; for d >= 1 a view-dependent term brighter when
    seen along the surface normal (strength ``shine``) plus small noise in every higher coefficient."""
    n = rgb.shape[0]
    K = (sh_degree + 1) ** 2
    sh = np.zeros((n, K, 3))
    sh[:, 0, :] = (rgb - 0.5) / SH_C0
    if sh_degree >= 1:
        sh[:, 1:, :] = (0.015 + 0.04 * shine) * rng.standard_normal((n, K - 1, 3))
        k = (0.08 + 0.5 * shine) * (1.0 + 0.2 * rng.standard_normal(n))
        # Inria basis: -C1 y sh1 + C1 z sh2 - C1 x sh3; value = -k C1 (d . n) for view direction d
        sh[:, 1, :] += (k * normal[:, 1])[:, None]
        sh[:, 2, :] += (-k * normal[:, 2])[:, None]
        sh[:, 3, :] += (k * normal[:, 0])[:, None]
    return sh


def logit(a):
    return _logit(np.asarray(a, np.float64))
