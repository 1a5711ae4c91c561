"""JSON bodies of the API, with numpy arrays in them (an answer's ``gaussian_ids``).

A category answer on a 10^6 city carries ~377k ids: ``json.dumps`` of their list takes ~60 ms and
``tolist`` ~16 ms, on the event loop, where health checks wait. orjson (the ``serve`` extra) writes an int64
array as it lies in memory in ~4 ms, the same values as ``json.dumps(..., separators=(",", ":"))`` of its
list (integers and text byte for byte; a float's form may differ, 3e-7 for 3e-07:
tests/test_serve_encode.py). Without orjson the standard library does it, arrays as lists.
"""

from __future__ import annotations

import json

import numpy as np
from starlette.responses import Response

try:
    import orjson
except ImportError:  # the standard library then
    orjson = None


def _plain(obj):
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")


def dumps(content, *, fast: bool = True) -> bytes:
    """UTF-8 JSON of ``content`` (dicts, lists, str, numbers, numpy arrays and scalars). ``fast``: orjson
    when installed. JSON has no NaN or infinity: orjson writes null for them, the standard library refuses
    them (ValueError); an answer holds none (scores in [0, 1], centroids and boxes of finite positions)."""
    if fast and orjson is not None:
        try:
            return orjson.dumps(content, option=orjson.OPT_SERIALIZE_NUMPY)
        except orjson.JSONEncodeError:
            pass  # what orjson's numpy path does not take (a non-contiguous array, an object dtype): below
    return json.dumps(content, ensure_ascii=False, allow_nan=False, separators=(",", ":"),
                      default=_plain).encode("utf-8")


class FastJSONResponse(Response):
    """starlette's JSONResponse, its body made by ``dumps``."""

    media_type = "application/json"

    def render(self, content) -> bytes:
        return dumps(content)
