"""Surface samplers, rotations, budgets and texts of the synthetic scenes."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qg_dist.synth.layout import InstanceSpec, allocate, assign_texts
from qg_dist.synth.primitives import (Material, ellipsoid, frame_from_axis, frustum, matrix_from_quat,
                                      quat_from_matrix, rect, sample_patch, split_patch)

MAT = Material((0.5, 0.5, 0.5))


def _rand_rot(rng, n):
    q = rng.standard_normal((n, 4))
    return matrix_from_quat(q)


def test_quat_from_matrix_round_trip():
    rng = np.random.default_rng(0)
    R = _rand_rot(rng, 500)
    R[:5] = np.eye(3)  # w-dominant
    R[5] = np.diag([1.0, -1.0, -1.0])  # 180 degrees about x: the other branches
    R[6] = np.diag([-1.0, 1.0, -1.0])
    R[7] = np.diag([-1.0, -1.0, 1.0])
    q = quat_from_matrix(R)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)
    assert np.allclose(matrix_from_quat(q), R, atol=1e-9)


def _check_gaussians(g, n):
    assert g["pos"].shape == (n, 3) and g["log_scale"].shape == (n, 3) and g["quat"].shape == (n, 4)
    R = matrix_from_quat(g["quat"])
    nrm = R[:, :, 2]
    assert np.allclose(np.abs((nrm * g["normal"]).sum(1)), 1.0, atol=1e-6)  # third axis = surface normal
    s = np.exp(g["log_scale"])
    assert np.all(s[:, 2] < 0.2 * np.minimum(s[:, 0], s[:, 1]))  # flat along the normal
    return s


def test_rect_gaussians_lie_on_the_plane_and_cover_it():
    rng = np.random.default_rng(1)
    p = rect((1, 2, 3), (4, 0, 0), (0, 0, 2), MAT)
    n = 2000
    g = sample_patch(p, n, rng)
    s = _check_gaussians(g, n)
    assert np.abs(g["pos"][:, 1] - 2).max() < 0.05  # plane y = 2 (offsets along the normal are tiny)
    assert g["pos"][:, 0].min() >= 1 and g["pos"][:, 0].max() <= 5
    assert g["pos"][:, 2].min() >= 3 and g["pos"][:, 2].max() <= 5
    layers = (2 * math.pi * s[:, 0] * s[:, 1]).sum() / 8.0  # covered area / surface area
    assert 1.5 < layers < 3.5
    # jittered grid: no big hole (every 0.25 m cell of the rect holds a centre)
    h, _, _ = np.histogram2d(g["pos"][:, 0], g["pos"][:, 2], bins=(16, 8), range=((1, 5), (3, 5)))
    assert h.min() >= 1


def test_frustum_and_ellipsoid_points_on_surface():
    rng = np.random.default_rng(2)
    R = frame_from_axis((1, 1, 0))
    c = np.array([1.0, -1.0, 0.5])
    g = sample_patch(frustum(c, R, 0.5, 0.2, 0.0, 1.0, MAT), 3000, rng)
    _check_gaussians(g, 3000)
    loc = (g["pos"] - c) @ R
    r = np.hypot(loc[:, 0], loc[:, 1])
    assert np.allclose(r, 0.5 - 0.3 * loc[:, 2], atol=0.02)
    # area-uniform: the wide half of a cone holds more points than the narrow half, as its area
    lo = np.mean(loc[:, 2] < 0.5)
    assert abs(lo - (0.5 + 0.35) / (0.5 + 0.2) / 2) < 0.04
    g = sample_patch(ellipsoid(c, (0.3, 0.3, 0.6), np.eye(3), MAT), 3000, rng)
    _check_gaussians(g, 3000)
    d = (g["pos"] - c) / [0.3, 0.3, 0.6]
    assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=0.06)


def test_split_patch_covers_the_same_surface():
    p = rect((0, 0, 0), (10, 0, 0), (0, 1, 0), MAT)
    strips = split_patch(p, 4)
    assert [s.urange for s in strips] == [(0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0)]
    rng = np.random.default_rng(3)
    xs = np.concatenate([sample_patch(s, 100, rng)["pos"][:, 0] for s in strips])
    assert xs.min() >= 0 and xs.max() <= 10
    assert np.histogram(xs, bins=4, range=(0, 10))[0].tolist() == [100, 100, 100, 100]


@given(st.lists(st.floats(0.0, 1e6), min_size=1, max_size=50).filter(lambda w: sum(w) > 0),
       st.integers(0, 10**9))
@settings(max_examples=60, deadline=None)
def test_allocate_is_exact_and_proportional(w, n):
    c = allocate(w, n)
    assert c.sum() == n and (c >= 0).all()
    exact = np.asarray(w) / sum(w) * n
    assert np.all(np.abs(c - exact) < 1.0 + 1e-6)


def _inst(*cands, aliases=()):
    return InstanceSpec("x", {}, list(cands), (0, 0, 0), (1, 1, 1), aliases=tuple(aliases))


def test_texts_are_unique_and_unambiguous():
    tall = _inst("oak tree", "tall oak tree", "oak tree on Elm Street")
    mid = _inst("oak tree", "oak tree", "oak tree on Oak Avenue")  # no size word: must not take "oak tree"
    red = _inst("red car", "red sedan")
    taxi = _inst("taxi", "yellow taxi", aliases=["yellow car"])
    yellow = _inst("yellow car", "yellow hatchback")
    same1 = _inst("grey lamp", "grey lamp on 1st Street")
    same2 = _inst("grey lamp", "grey lamp on 1st Street")
    insts = [tall, mid, red, taxi, yellow, same1, same2]
    assign_texts(insts)
    assert tall.text == "tall oak tree" and mid.text == "oak tree on Oak Avenue"
    assert red.text == "red car" and taxi.text == "taxi" and yellow.text == "yellow hatchback"
    assert same1.text != same2.text and "number" in same1.text
    assert len({i.text for i in insts}) == len(insts)
