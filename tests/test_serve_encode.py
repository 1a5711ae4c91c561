"""serve/encode.py: the fast JSON path writes what the standard library writes."""

import json

import numpy as np
import pytest

from qg_dist.serve import encode


def _answer(rng):
    ids = np.sort(rng.choice(1_000_000, 5000, replace=False)).astype(np.int64)
    return {"kind": "query", "query": "café \"tall\" building ✓", "seconds": 0.1234, "timings": {"lift": 0.5},
            "views_used": 7, "instances": [
                {"rank": 0, "n_gaussians": len(ids), "gaussian_ids": ids, "centroid": [np.float64(1.5), -2.25, 3e-7],
                 "bbox_min": list(np.array([0.1, 0.2, 0.3])), "bbox_max": [1, 2, 3], "score": np.float32(0.5).item()},
                {"rank": 1, "n_gaussians": 0, "gaussian_ids": np.empty(0, np.int64), "centroid": [0.0, 0.0, 0.0],
                 "bbox_min": [0, 0, 0], "bbox_max": [0, 0, 0], "score": 0.0}]}


def test_fast_and_plain_write_the_same_values():
    if encode.orjson is None:
        pytest.skip("orjson (the serve extra) is not installed")
    ans = _answer(np.random.default_rng(0))
    fast, plain = encode.dumps(ans), encode.dumps(ans, fast=False)
    assert json.loads(fast) == json.loads(plain)  # floats may differ in form only: 3e-7 against 3e-07
    ids = {"gaussian_ids": ans["instances"][0]["gaussian_ids"], "rank": 3, "query": ans["query"]}
    assert encode.dumps(ids) == encode.dumps(ids, fast=False)  # integers and text: the same bytes
    back = json.loads(fast)
    back = json.loads(fast)
    assert back["instances"][0]["gaussian_ids"] == ans["instances"][0]["gaussian_ids"].tolist()
    assert back["instances"][1]["gaussian_ids"] == [] and back["query"] == ans["query"]


def test_arrays_orjson_cannot_take_fall_back():
    strided = np.arange(20, dtype=np.int64)[::3]  # not C-contiguous
    body = {"a": strided, "b": np.arange(4, dtype=np.uint8).reshape(2, 2), "c": np.int32(7)}
    assert json.loads(encode.dumps(body)) == {"a": strided.tolist(), "b": [[0, 1], [2, 3]], "c": 7}
    assert encode.dumps(body) == encode.dumps(body, fast=False)


def test_what_json_has_no_form_for_is_refused():
    with pytest.raises(TypeError, match="set"):
        encode.dumps({"x": {1, 2}}, fast=False)
    with pytest.raises(ValueError):
        encode.dumps({"x": float("nan")}, fast=False)


def test_response_renders_numpy():
    r = encode.FastJSONResponse({"ids": np.array([3, 1, 2], np.int64)}, status_code=201)
    assert r.status_code == 201 and r.headers["content-type"] == "application/json"
    assert json.loads(r.body) == {"ids": [3, 1, 2]}
