"""Safe folder names from untrusted query text."""

from __future__ import annotations

import hashlib
import re
import unicodedata

_MAX = 60


def slugify(text: str) -> str:
    """A file-system-safe, non-empty slug: ASCII letters, digits and '-', never '.', '..' or a path.

    Any length and any Unicode are accepted; long or non-ASCII queries get a short hash suffix so distinct
    queries keep distinct folders."""
    norm = unicodedata.normalize("NFKD", " ".join(text.casefold().split()))
    ascii_part = re.sub(r"[^a-z0-9]+", "-", norm.encode("ascii", "ignore").decode()).strip("-")
    exact = ascii_part.replace("-", " ") == " ".join(text.casefold().split())
    if not ascii_part or len(ascii_part) > _MAX or not exact:
        digest = hashlib.sha1(text.encode("utf-8")).hexdigest()[:8]
        ascii_part = (ascii_part[:_MAX].strip("-") + "-" + digest).strip("-")
    return ascii_part
