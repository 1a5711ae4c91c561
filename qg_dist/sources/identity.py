"""Content identities for cache keys: a digest of JSON-able parts, and a file's (path, size, mtime)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path


def digest(*parts) -> str:
    """32 hex digits of SHA-256 over the parts (bytes as they are, anything else as sorted JSON)."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p if isinstance(p, bytes) else json.dumps(p, sort_keys=True, default=str).encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def file_identity(path: str | os.PathLike | None) -> list | None:
    """[absolute path, size, mtime_ns] of a file or folder (None for None); a re-written file is new."""
    if path is None:
        return None
    p = Path(path).resolve()
    try:
        st = p.stat()
    except OSError:
        return [str(p), None, None]
    return [str(p), st.st_size, st.st_mtime_ns]
