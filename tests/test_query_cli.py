"""End to end through `qg`: batch, query, eval, the two-step masks workflow, and user mistakes."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from qg_dist.cli.main import main
from qg_dist.scene.io import load_scene
from qg_dist.scene.labels import read_labels
from qg_dist.util.images import save_png

QUERIES = ["pink teddy bear", "navy vase", "silver bowl", "snowman figurine", "cactus in a white pot"]


def _instances(d):
    return json.loads((d / "instances.json").read_text())["instances"]


@pytest.fixture(scope="module")
def batch_out(indoor_small, tmp_path_factory):
    out = tmp_path_factory.mktemp("batch")
    qfile = out / "queries.txt"
    qfile.write_text("\n".join(QUERIES + ["# a comment", "", "purple elephant"]) + "\n")
    assert main(["batch", str(indoor_small / "scene.ply"), "--queries", str(qfile), "--out", str(out / "res")]) == 0
    return out / "res"


def test_batch_table_contract(indoor_small, batch_out):
    t = pq.read_table(batch_out / "instances.parquet")
    assert set(t.column("query").to_pylist()) == set(QUERIES)  # the unmatched query has no row
    scene = load_scene(indoor_small / "scene.ply")
    for row in t.to_pylist():
        ids = np.asarray(row["gaussian_ids"])
        assert row["rank"] == 0 and row["n_gaussians"] == len(ids) > 0
        assert ids.dtype == np.int64 and np.all(np.diff(ids) > 0) and ids.max() < len(scene)
        p = scene.positions[ids].astype(np.float64)
        np.testing.assert_allclose(row["centroid"], p.mean(0), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(row["bbox_min"], p.min(0))
        np.testing.assert_allclose(row["bbox_max"], p.max(0))
        assert 0 < row["score"] <= 1 and row["views_used"] >= 3
        assert all(row[f"time_{s}_s"] >= 0 for s in ("render", "segment", "lift", "fusion", "cluster", "completion"))
    assert t.schema.field("gaussian_ids").type.value_type.bit_width == 64


def test_batch_writes_instance_plys_that_match_the_ids(indoor_small, batch_out):
    scene = load_scene(indoor_small / "scene.ply")
    row = pq.read_table(batch_out / "instances.parquet").to_pylist()[0]
    sub = load_scene(batch_out / "pink-teddy-bear" / "instance_0.ply")
    np.testing.assert_array_equal(sub.positions, scene.positions[row["gaussian_ids"]])
    np.testing.assert_array_equal(sub.sh, scene.sh[row["gaussian_ids"]])
    assert (batch_out / "pink-teddy-bear" / "preview.png").stat().st_size > 1000
    assert json.loads((batch_out / "run.json").read_text())["queries"][-1] == "purple elephant"


def test_retrieval_quality_on_clean_masks(indoor_small, batch_out, capsys):
    assert main(["eval", str(indoor_small / "scene.ply"), "--results", str(batch_out)]) == 0
    rows = {r["query"]: r for r in pq.read_table(batch_out / "eval.parquet").to_pylist()}
    assert rows["MEAN"]["iou_2d"] > 0.9, rows
    assert all(rows[q]["iou_2d"] > 0.8 for q in QUERIES), rows
    assert np.isnan(rows["purple elephant"]["iou_2d"]) and rows["purple elephant"]["pred_gaussians"] == 0
    assert "MEAN" in capsys.readouterr().out


def test_each_stage_keeps_precision_under_degraded_masks(indoor_small, tmp_path):
    from qg_dist.cameras.inria_json import read_cameras_json
    from qg_dist.config import Config, QueryConfig
    from qg_dist.run.session import QuerySession
    from qg_dist.scene.labels import read_instances
    from qg_dist.segment.annotations import AnnotationSegmenter
    from qg_dist.segment.degrade import Degradation
    from qg_dist.sources import MemorySource

    scene = load_scene(indoor_small / "scene.ply")
    labels = read_labels(indoor_small / "labels.npy", len(scene))
    _, inst = read_instances(indoor_small / "instances.json")
    source = MemorySource(scene, indoor_small / "scene.ply", labels=labels)
    seg = AnnotationSegmenter(inst, degradation=Degradation(dilate=4, drop=0.2, blobs=2, seed=1))
    with QuerySession(source, read_cameras_json(indoor_small / "cameras.json"), Config(), seg) as s:
        res = s.query("navy vase")
    gt = np.flatnonzero(labels == next(i.id for i in inst if i.text == "navy vase"))
    prec = {k: np.isin(v, gt).mean() for k, v in res.stage_ids.items()}
    rec = {k: np.isin(gt, v).mean() for k, v in res.stage_ids.items()}
    assert prec["lift"] < 0.5  # blobs and dilation pollute raw lifting ...
    assert prec["completion"] > 0.9 and rec["completion"] > 0.7, (prec, rec)  # ... the pipeline cleans it
    assert rec["completion"] >= rec["cluster"]  # completion only adds
    assert QueryConfig().cluster == "multi-stage"


def test_two_step_masks_workflow_matches_annotations(indoor_small, batch_out, tmp_path):
    """qg render --format npz the views, segment them 'elsewhere' (here: from the labels), qg query --segmenter masks."""
    renders = tmp_path / "renders"
    assert main(["render", str(indoor_small / "scene.ply"), "--cameras", str(indoor_small / "cameras.json"),
                 "--out", str(renders), "--format", "npz"]) == 0
    labels = read_labels(indoor_small / "labels.npy")
    target = next(i["id"] for i in _instances(indoor_small) if i["text"] == "navy vase")
    masks = tmp_path / "masks"
    for f in sorted(renders.glob("*.npz")):
        z = np.load(f)
        assert set(z.files) == {"rgb", "alpha", "depth", "max_id", "max_weight"} and z["max_id"].dtype == np.int64
        mid = z["max_id"]
        save_png(masks / f"{f.stem}.png", (mid >= 0) & (labels[np.maximum(mid, 0)] == target))
    out = tmp_path / "res"
    assert main(["query", str(indoor_small / "scene.ply"), "navy vase", "--segmenter", "masks", "--masks",
                 str(masks), "--out", str(out)]) == 0
    ours = np.asarray(pq.read_table(out / "instances.parquet").column("gaussian_ids")[0].as_py())
    ref = [r for r in pq.read_table(batch_out / "instances.parquet").to_pylist() if r["query"] == "navy vase"][0]
    ref = np.asarray(ref["gaussian_ids"])
    gt = np.flatnonzero(labels == target)
    assert np.isin(ours, gt).mean() > 0.95 and np.isin(gt, ours).mean() > 0.8
    assert len(np.intersect1d(ours, ref)) / len(np.union1d(ours, ref)) > 0.8


def test_multi_returns_every_instance_of_a_category(city_small, tmp_path):
    inst = _instances(city_small)
    cats = {}
    for i in inst:
        cats.setdefault(i["category"], []).append(i)
    cat, members = max(((c, m) for c, m in cats.items() if c not in ("building",)), key=lambda cm: len(cm[1]))
    assert len(members) >= 2
    out = tmp_path / "multi"
    assert main(["query", str(city_small / "scene.ply"), cat, "--multi", "--out", str(out)]) == 0
    rows = pq.read_table(out / "instances.parquet").to_pylist()
    labels = read_labels(city_small / "labels.npy")
    found = set()
    for r in rows:
        lab, cnt = np.unique(labels[np.asarray(r["gaussian_ids"])], return_counts=True)
        found.add(int(lab[np.argmax(cnt)]))
    assert [r["rank"] for r in rows] == list(range(len(rows)))
    assert len(found & {m["id"] for m in members}) >= 2, (cat, rows and len(rows))


@pytest.mark.parametrize("argv, message", [
    (["query", "{scene}", "", "--out", "{tmp}/o"], "query text is empty"),
    (["query", "{tmp}/missing.ply", "car", "--out", "{tmp}/o"], "missing.ply"),
    (["query", "{bad}", "car", "--out", "{tmp}/o"], "bad.ply"),
    (["query", "{scene}", "car", "--segmenter", "masks", "--out", "{tmp}/o"], "--masks"),
    (["query", "{scene}", "car", "--segmenter", "masks", "--masks", "{tmp}", "--out", "{tmp}/o"], "no mask PNG"),
    (["query", "{scene}", "car", "--labels", "{tmp}/nolabels.npy", "--out", "{tmp}/o"], "nolabels.npy"),
    (["batch", "{scene}", "--queries", "{tmp}/none.txt", "--out", "{tmp}/o"], "none.txt"),
    (["eval", "{scene}", "--results", "{tmp}/nothing"], "instances.parquet"),
    (["render", "{scene}", "--cameras", "{tmp}/cams.json", "--out", "{tmp}/o"], "cams.json"),
])
def test_user_mistakes_exit_2_with_one_line(indoor_small, tmp_path, capsys, argv, message):
    bad = tmp_path / "bad.ply"
    bad.write_bytes((indoor_small / "scene.ply").read_bytes()[:5000])  # truncated
    (tmp_path / "cams.json").write_text(json.dumps([{"img_name": "a", "width": 4, "height": 4, "fx": 2, "fy": 2,
                                                     "position": [0, 0, 0], "rotation": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]}]))
    fill = {"scene": str(indoor_small / "scene.ply"), "tmp": str(tmp_path), "bad": str(bad)}
    rc = main([a.format(**fill) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2 and message in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if "error" in line]) == 1
    assert not (tmp_path / "o" / "instances.parquet").exists()
