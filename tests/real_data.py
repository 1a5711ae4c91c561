"""Where the real sample scenes are: ../shared/data/real beside the checkout (as CI lays it), else /work/shared."""

from pathlib import Path

_CANDIDATES = [Path(__file__).resolve().parents[2] / "shared" / "data" / "real", Path("/work/shared/data/real")]
REAL = next((p for p in _CANDIDATES if p.is_dir()), _CANDIDATES[0])
