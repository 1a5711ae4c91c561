"""Ray job: import a scene into a tile store (``qg tile``), e.g. onto object storage.

    python jobs/index_scene.py SCENE --out s3://bucket/city.zarr [--max-per-tile K] [--labels L.npy]
                               [--storage-option KEY=VALUE ...]

Resumable: re-running an interrupted import finishes it. Prints the store's summary as one JSON line.
"""

from __future__ import annotations

import json
import sys


def main(argv: list[str] | None = None) -> int:
    from qg_dist.cli.main import main as qg
    from qg_dist.cli.submit import results_location
    from qg_dist.store.reader import open_store

    argv = sys.argv[1:] if argv is None else list(argv)
    rc = qg(["tile", *argv])
    if rc:
        return rc
    out = results_location(argv)
    store = open_store(out)
    print(json.dumps({"store": store.url, "n_gaussians": store.n_gaussians, "n_tiles": store.n_tiles}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
