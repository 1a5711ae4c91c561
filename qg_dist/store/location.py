"""Where a store lives: a local folder, or an fsspec URL (``memory://``, ``file://``, ``s3://`` ...).

A plain path is opened with zarr's ``LocalStore``; anything with ``://`` with ``FsspecStore`` (``file://``
gets ``auto_mkdir``). Renaming a finished import into place is cheap and used on local folders and on the
``file`` and ``memory`` filesystems; on object stores (S3, GCS) an import writes at the final URL directly
and the ``complete`` attribute, written last, is what marks it finished.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

RENAMABLE_PROTOCOLS = {"file", "local", "memory"}


@dataclass
class Location:
    url: str  # as the user wrote it (plus any suffix)
    path: str  # local path, or the path inside ``fs``
    fs: object | None = None  # fsspec filesystem, None for a local folder
    storage_options: dict = field(default_factory=dict)

    @property
    def is_local(self) -> bool:
        return self.fs is None

    @property
    def protocol(self) -> str:
        if self.fs is None:
            return "local"
        p = self.fs.protocol
        return p[0] if isinstance(p, (tuple, list)) else p

    @property
    def can_rename(self) -> bool:
        return self.protocol in RENAMABLE_PROTOCOLS

    def with_suffix(self, suffix: str) -> "Location":
        return Location(self.url + suffix, self.path + suffix, self.fs, self.storage_options)

    def _key(self, key: str) -> str:
        return os.path.join(self.path, key) if self.fs is None else f"{self.path.rstrip('/')}/{key}"

    def has(self, key: str) -> bool:
        k = self._key(key)
        return os.path.exists(k) if self.fs is None else bool(self.fs.exists(k))

    def exists(self) -> bool:
        """A zarr hierarchy (root zarr.json) is here."""
        return self.has("zarr.json")

    def any_exists(self) -> bool:
        return os.path.exists(self.path) if self.fs is None else bool(self.fs.exists(self.path))

    def remove(self) -> None:
        if self.fs is None:
            if os.path.isdir(self.path):
                shutil.rmtree(self.path)
            elif os.path.exists(self.path):
                os.unlink(self.path)
        elif self.fs.exists(self.path):
            self.fs.rm(self.path, recursive=True)

    def rename_to(self, other: "Location") -> None:
        if self.fs is None:
            os.replace(self.path, other.path)
        else:
            self.fs.mv(self.path, other.path, recursive=True)

    def zarr_store(self, *, read_only: bool):
        from zarr.storage import FsspecStore, LocalStore

        if self.fs is None:
            if not read_only:
                Path(self.path).mkdir(parents=True, exist_ok=True)
            return LocalStore(self.path, read_only=read_only)
        opts = dict(self.storage_options)
        if self.protocol in ("file", "local"):
            opts.setdefault("auto_mkdir", True)
        return FsspecStore.from_url(self._url(), storage_options=opts or None, read_only=read_only)

    def _url(self) -> str:
        return self.url


def parse_location(url: str | os.PathLike, storage_options: dict | None = None) -> Location:
    s = os.fspath(url)
    if "://" not in s:
        return Location(s.rstrip("/") or s, os.path.abspath(s))
    import fsspec

    opts = dict(storage_options or {})
    fs, path = fsspec.core.url_to_fs(s, **opts)
    return Location(s.rstrip("/"), path.rstrip("/"), fs, opts)
