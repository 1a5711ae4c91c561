"""Ray job: import a scene into a tile store (``qg tile``), e.g. onto object storage.

    python jobs/index_scene.py SCENE --out s3://bucket/city.zarr [--max-per-tile K] [--labels L.npy]
                               [--part-rows N] [--storage-option KEY=VALUE ...] [--executor ray]

With ``--executor ray`` the cluster builds and writes the kd subtrees ("parts"), one Ray task each, while
the job's driver samples and partitions the scene: SCENE and STORE must then be reachable from every node
under the same names (a shared folder, or an fsspec URL for the store). Inside a submitted job Ray
connects to the job's cluster by itself; ``--address`` names another. Without it the job imports in its
own process. Resumable: re-running an interrupted import finishes it. Prints the store's summary as one
JSON line.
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
    print(json.dumps({"store": store.url, "n_gaussians": store.n_gaussians, "n_tiles": store.n_tiles,
                      "n_parts": int(store.attrs.get("n_parts", 1))}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
