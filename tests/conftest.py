"""Shared fixtures: small labelled scenes made by `qg synth`, once per test session."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def indoor_small(tmp_path_factory):
    """A 20k-Gaussian labelled indoor scene with 160x120 cameras (scene.ply, labels.npy, instances.json, cameras.json)."""
    from qg_dist.synth.build import synth_scene

    out = tmp_path_factory.mktemp("indoor")
    synth_scene("indoor", 20_000, 3, out, width=160, height=120, n_cameras=24)
    return out


@pytest.fixture(scope="session")
def city_small(tmp_path_factory):
    """A 60k-Gaussian labelled city with 192x108 cameras."""
    from qg_dist.synth.build import synth_scene

    out = tmp_path_factory.mktemp("city")
    synth_scene("city", 60_000, 1, out, width=192, height=108, n_cameras=32)
    return out
