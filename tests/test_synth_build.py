"""qg synth: exact N, determinism, bucket shuffle == in-memory, file contracts, labels, visibility."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData

from qg_dist.cameras.inria_json import read_cameras_json
from qg_dist.scene.ply_write import inria_property_names
from qg_dist.synth import build
from qg_dist.synth.camera_plan import scenery
from qg_dist.synth.build import generate_scene, make_plan, synth_scene
from qg_dist.synth.city import grid_for
from qg_dist.synth.visibility import visibility_matrix

FILES = ("scene.ply", "labels.npy", "instances.json", "cameras.json")


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    out = tmp_path_factory.mktemp("city")
    plan = synth_scene("city", 30_011, 7, out, n_cameras=40)
    return out, plan


def _bytes(d):
    return {f: (d / f).read_bytes() for f in FILES}


def test_exact_n_and_ply_contract(city):
    out, plan = city
    ply = PlyData.read(str(out / "scene.ply"))
    v = ply["vertex"]
    assert v.count == 30_011
    assert [p.name for p in v.properties] == inria_property_names(0, False)
    assert all(p.val_dtype in ("float32", "f4", "float") for p in v.properties)
    labels = np.load(out / "labels.npy")
    assert labels.dtype == np.int32 and labels.shape == (30_011,)
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)  # no temporary files left


def test_instances_json_matches_labels(city):
    out, plan = city
    labels = np.load(out / "labels.npy")
    doc = json.loads((out / "instances.json").read_text())
    assert set(doc) == {"scene", "instances"} and isinstance(doc["scene"], str)
    inst = doc["instances"]
    assert [i["id"] for i in inst] == list(range(len(inst)))
    for i in inst:
        assert set(i) == {"id", "category", "text", "attributes", "count"}
        assert isinstance(i["attributes"], dict) and i["category"] and i["text"]
    texts = [i["text"] for i in inst]
    assert len(set(texts)) == len(texts)
    assert labels.min() == -1 and labels.max() == len(inst) - 1
    counts = np.bincount(labels[labels >= 0], minlength=len(inst))
    assert counts.tolist() == [i["count"] for i in inst]
    assert all(c > 0 for c in counts)
    cats = {i["category"] for i in inst}
    assert {"building", "car", "tree"} <= cats


def test_cameras_json_readable_and_every_instance_visible(city):
    out, plan = city
    cams = read_cameras_json(out / "cameras.json")
    assert len(cams) == len(plan.cameras) >= 40
    assert [c.name for c in cams] == [c.name for c in plan.cameras]
    assert all((c.width, c.height) == (960, 540) for c in cams)
    vis = visibility_matrix(cams, scenery(plan.layout))
    assert np.array_equal(vis, plan.visibility)
    views = vis.sum(axis=0)
    assert views.min() >= 3, views
    query = vis[np.arange(len(cams)) % 8 != 0].sum(axis=0)
    assert query.min() >= 3


def test_deterministic_and_seed_dependent(tmp_path, city):
    out, _ = city
    synth_scene("city", 30_011, 7, tmp_path / "a", n_cameras=40)
    assert _bytes(tmp_path / "a") == _bytes(out)
    synth_scene("city", 30_011, 8, tmp_path / "b", n_cameras=40)
    assert (tmp_path / "b" / "scene.ply").read_bytes() != (out / "scene.ply").read_bytes()


def test_bucket_shuffle_gives_the_in_memory_bytes(tmp_path, monkeypatch, city):
    out, _ = city
    monkeypatch.setattr(build, "FLUSH", 1000)  # many small scatters
    plan = synth_scene("city", 30_011, 7, tmp_path / "b", n_cameras=40, bucket_bytes=64 << 10)
    assert plan.report["buckets"] == 32  # 30011 * 68 bytes / 64 KiB -> 32 buckets: the file path ran
    assert _bytes(tmp_path / "b") == _bytes(out)
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == sorted(FILES)


def test_in_memory_scene_equals_file(city):
    out, plan = city
    scene, labels = generate_scene(plan)
    v = PlyData.read(str(out / "scene.ply"))["vertex"].data
    assert np.array_equal(scene.positions[:, 0], v["x"]) and np.array_equal(scene.opacity, v["opacity"])
    assert np.array_equal(labels, np.load(out / "labels.npy"))


def test_file_order_has_no_spatial_order(city):
    out, plan = city
    scene, labels = generate_scene(plan)
    idx = np.arange(len(labels))
    for a in range(3):
        assert abs(np.corrcoef(idx, scene.positions[:, a])[0, 1]) < 0.05
    same = np.mean(labels[1:] == labels[:-1])
    p = np.bincount(labels + 1) / len(labels)
    assert same < (p ** 2).sum() + 0.02  # what a random order gives


def test_gaussians_look_trained(city):
    _, plan = city
    scene, labels = generate_scene(plan)
    s = np.sort(np.exp(scene.scales), axis=1)
    surf = labels >= 0
    assert np.median(s[surf, 0] / s[surf, 2]) < 0.15  # flat: one axis tiny
    a = scene.alpha()
    assert np.median(a[surf]) > 0.75  # mostly opaque surfaces
    assert np.mean(a < 0.3) > 0.01  # floaters, haze, low-opacity tail
    qn = np.linalg.norm(scene.quats, axis=1)
    assert qn.std() > 0.05  # unnormalised, like trained files
    rgb = scene.base_rgb()
    assert rgb.min() >= 0 and rgb.max() <= 1.0


def test_sh_degree_3_round_trip(tmp_path):
    plan = make_plan("indoor", 5_000, 1, sh_degree=3, n_cameras=16)
    build.write_outputs(plan, tmp_path)
    v = PlyData.read(str(tmp_path / "scene.ply"))["vertex"]
    assert v.count == 5_000 and len(v.properties) == 14 + 45
    scene, _ = generate_scene(plan)
    assert scene.sh.shape == (5_000, 16, 3)
    k = 15
    for c in range(3):
        for j in (0, 7, 14):
            assert np.array_equal(v.data[f"f_rest_{c * k + j}"], scene.sh[:, 1 + j, c])
    assert np.abs(scene.sh[:, 1:]).max() > 0.01  # view-dependent colour present


def test_indoor_regime(tmp_path):
    plan = synth_scene("indoor", 20_000, 0, tmp_path)
    inst = plan.layout.instances
    assert 15 <= len(inst) <= 40
    assert len({i.text for i in inst}) == len(inst)
    assert plan.visibility.sum(axis=0).min() >= 3
    labels = np.load(tmp_path / "labels.npy")
    assert labels.shape == (20_000,)
    assert "table" in {i.category for i in inst}


def test_failed_write_leaves_no_files(tmp_path, monkeypatch):
    plan = make_plan("city", 5_000, 0, n_cameras=12)

    def boom(*a, **k):
        raise RuntimeError("disk on fire")

    monkeypatch.setattr(build, "records_to_scene", boom)
    with pytest.raises(RuntimeError):
        build.write_outputs(plan, tmp_path / "o", bucket_bytes=16 << 10)
    assert list((tmp_path / "o").iterdir()) == []


def test_bad_arguments():
    with pytest.raises(ValueError, match="Gaussians"):
        make_plan("city", 10, 0)
    with pytest.raises(ValueError, match="SH degree"):
        make_plan("city", 10_000, 0, sh_degree=4)
    with pytest.raises(ValueError, match="kind"):
        make_plan("forest", 10_000, 0)


def test_city_grows_with_n_and_keeps_texts_unique():
    assert grid_for(10_000) == (1, 1)
    assert grid_for(1_000_000) == (2, 2)
    nx, ny = grid_for(100_000_000)
    assert nx * ny >= 400
    plan = make_plan("city", 1_000_000, 0)
    n1 = len(plan.layout.instances)
    assert 20 <= n1 <= 65
    assert plan.visibility.sum(axis=0).min() >= 3
    big = make_plan("city", 4_000_000, 0, n_cameras=60)
    texts = [i.text for i in big.layout.instances]
    assert len(texts) > 2 * n1 and len(set(texts)) == len(texts)
    assert sum(c for _, c in big.work) == 4_000_000


def test_background_clouds_stop_growing_past_the_reference_size():
    """Haze, floaters and sky keep their opacity at any N: their count is a share of N up to CLOUD_REF_N
    and that of CLOUD_REF_N beyond it, so a 10^7 city is not ten times as foggy as a 10^6 one."""
    from qg_dist.synth.city import REGIME
    from qg_dist.synth.layout import CLOUD_REF_N, finalize
    from qg_dist.synth.primitives import CLOUD

    def cloud_count(n: int) -> int:
        layout = REGIME.layout(n, 3)
        work = finalize(layout, n)
        return sum(c for p, c in work if p.kind == CLOUD)

    small, ref, big = cloud_count(CLOUD_REF_N // 4), cloud_count(CLOUD_REF_N), cloud_count(8 * CLOUD_REF_N)
    assert 0 < small < ref
    assert abs(small * 4 - ref) <= 0.02 * ref  # proportional up to the reference size
    assert abs(big - ref) <= 0.02 * ref  # flat beyond it
