"""Ray job: run a batch of text queries on one scene and write the results table (Parquet).

    python jobs/batch_query.py SCENE --queries QUERIES.txt --out RESULTS/ [any qg batch option ...]

Runs ``qg batch`` (every view rendered once for the whole batch) and checks that RESULTS/instances.parquet
was written; prints its path and row count as one JSON line (what ``qg submit --wait`` shows at the end).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    import pyarrow.parquet as pq

    from qg_dist.cli.main import main as qg
    from qg_dist.cli.submit import results_location

    argv = sys.argv[1:] if argv is None else list(argv)
    rc = qg(["batch", *argv])
    if rc:
        return rc
    table = Path(results_location(argv)) / "instances.parquet"
    if not table.is_file():
        print(f"batch_query: {table} was not written", file=sys.stderr)
        return 1
    print(json.dumps({"results": str(table), "rows": pq.read_metadata(table).num_rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
