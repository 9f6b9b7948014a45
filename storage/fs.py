"""Where results live: a local folder, a shared mount, or any fsspec URL
(``s3://bucket/prefix``, ``memory://x``, ...).

Every storage module reaches its bytes through a :class:`Root`, so the same
code writes a results folder on a laptop and in an object store. What an
object store lacks, a ``Root`` makes up for in the one place it matters:

* **whole files**: a local file is written under a temporary name and
  renamed; an object is one PUT, which a reader sees whole or not at all.
* **whole folders** (Zarr stores): a local folder is renamed into place. In
  an object store there is no rename, so the final store's root
  ``zarr.json`` is deleted first (the store now reads as absent), the
  staged objects are copied over, stale ones deleted, and the staged root
  ``zarr.json``, which says ``complete``, is copied last: that copy is the
  commit. A reader refuses a store without it.
* **locks** (two runs upserting one table partition): ``flock`` on a local
  file system (released by the kernel if the process dies); in an object
  store, a lock object created with ``If-None-Match`` (fsspec's ``"xb"``
  mode), removed on release, and broken when older than
  :data:`LEASE_S` (its holder died).

Credentials and endpoints come from fsspec's usual configuration: the
``AWS_*`` variables, or ``FSSPEC_S3='{"client_kwargs": {"endpoint_url": ...}}'``.
"""
from __future__ import annotations

import fcntl
import json
import os
import posixpath
import shutil
import socket
import time
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import fsspec
from fsspec.implementations.local import LocalFileSystem

from storage.atomic import replace_tree, write_bytes_atomic

#: A lock object older than this (seconds) belongs to a dead run.
LEASE_S = 600.0
#: Seconds between attempts to take a held lock.
LOCK_POLL_S = 0.05


class Root:
    """A results root given as a local path or an fsspec URL.

    Picklable (it carries only the URL; the file system is made again in a
    worker, from fsspec's configuration there).
    """

    def __init__(self, url: str | os.PathLike):
        url = os.fspath(url)
        self.url = url.rstrip("/") if "://" in url else os.path.abspath(url)
        self._fs = None
        self._path = None

    def __getstate__(self) -> dict:
        return {"url": self.url, "_fs": None, "_path": None}

    def __repr__(self) -> str:
        return f"Root({self.url!r})"

    def __str__(self) -> str:
        return self.url

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Root) and other.url == self.url

    def __hash__(self) -> int:
        return hash(self.url)

    # -- where --------------------------------------------------------------
    def _resolve(self) -> None:
        if self._fs is None:
            self._fs, self._path = fsspec.core.url_to_fs(self.url)

    @property
    def fs(self) -> fsspec.AbstractFileSystem:
        self._resolve()
        return self._fs

    @property
    def local(self) -> bool:
        return isinstance(self.fs, LocalFileSystem)

    def path(self, *parts: str) -> str:
        """The file system path of ``parts`` under the root."""
        self._resolve()
        return posixpath.join(self._path, *parts) if parts else self._path

    def show(self, *parts: str) -> str | Path:
        """``parts`` as the user named the root: a ``Path`` for a local
        root, a URL otherwise (for messages and return values)."""
        if self.local:
            return Path(self.path(*parts))
        return posixpath.join(self.url, *parts) if parts else self.url

    # -- files --------------------------------------------------------------
    def exists(self, *parts: str) -> bool:
        return self.fs.exists(self.path(*parts))

    def read_bytes(self, *parts: str) -> bytes | None:
        """A file's bytes, or None if it is not there."""
        try:
            return self.fs.cat_file(self.path(*parts))
        except (FileNotFoundError, NotADirectoryError, IsADirectoryError):
            return None

    def write_bytes(self, parts: tuple[str, ...] | list[str], data: bytes) -> None:
        """Write a whole file that a reader sees whole or not at all."""
        target = self.path(*parts)
        if self.local:
            write_bytes_atomic(target, data)
        else:
            self.fs.pipe_file(target, data)

    def write_if_changed(self, parts: tuple[str, ...] | list[str], data: bytes) -> bool:
        """Write ``data`` unless the file already holds exactly it."""
        if self.read_bytes(*parts) == data:
            return False
        self.write_bytes(parts, data)
        return True

    def children(self, *parts: str) -> list[str]:
        """Names directly under a folder, sorted (empty if it is absent)."""
        folder = self.path(*parts)
        try:
            found = self.fs.ls(folder, detail=False)
        except FileNotFoundError:
            return []
        names = {posixpath.basename(p.rstrip("/")) for p in found}
        return sorted(n for n in names if n and posixpath.join(folder, n) != folder)

    def makedirs(self, *parts: str) -> None:
        if self.local:
            os.makedirs(self.path(*parts), exist_ok=True)
        # an object store has no folders: a prefix exists when an object does

    def remove_tree(self, *parts: str) -> None:
        target = self.path(*parts)
        if self.local:
            shutil.rmtree(target, ignore_errors=True)
            return
        try:
            self.fs.rm(target, recursive=True)
        except FileNotFoundError:
            pass

    # -- Zarr ---------------------------------------------------------------
    def zarr_store(self, *parts: str, read_only: bool = False):
        """A Zarr store over the folder ``parts``."""
        import zarr

        if self.local:
            return zarr.storage.LocalStore(self.path(*parts), read_only=read_only)
        # fsspec's configuration applies to the store's own (async) file system
        return zarr.storage.FsspecStore.from_url(posixpath.join(self.url, *parts),
                                                 read_only=read_only)

    def replace_tree(self, staging: tuple[str, ...], final: tuple[str, ...]) -> None:
        """Put the folder ``staging`` in the place of ``final`` (see module doc)."""
        if self.local:
            replace_tree(self.path(*staging), self.path(*final))
            return
        fs, src, dst = self.fs, self.path(*staging), self.path(*final)
        head = posixpath.join(dst, "zarr.json")
        if fs.exists(head):
            fs.rm_file(head)  # from here on the old store reads as absent
        fs.invalidate_cache(dst)
        staged = {posixpath.relpath(p, src) for p in fs.find(src)}
        old = {posixpath.relpath(p, dst) for p in fs.find(dst)} if fs.exists(dst) else set()
        stale = [posixpath.join(dst, rel) for rel in sorted(old - staged)]
        if stale:
            fs.rm(stale)
        body = sorted(rel for rel in staged if rel != "zarr.json")
        if body:
            fs.copy([posixpath.join(src, r) for r in body], [posixpath.join(dst, r) for r in body])
        fs.copy(posixpath.join(src, "zarr.json"), head)  # the commit
        fs.rm(src, recursive=True)
        fs.invalidate_cache(dst)

    # -- locks --------------------------------------------------------------
    @contextmanager
    def lock(self, *parts: str) -> Iterator[None]:
        """An exclusive lock named ``parts/.lock`` (see module doc)."""
        if self.local:
            folder = self.path(*parts)
            os.makedirs(folder, exist_ok=True)
            with open(os.path.join(folder, ".lock"), "a+") as fh:
                fcntl.flock(fh, fcntl.LOCK_EX)
                try:
                    yield
                finally:
                    fcntl.flock(fh, fcntl.LOCK_UN)
            return
        name = self.path(*parts, ".lock")
        body = json.dumps({"host": socket.gethostname(), "pid": os.getpid(),
                           "token": uuid.uuid4().hex}).encode()
        while True:
            try:
                with self.fs.open(name, "xb") as fh:
                    fh.write(body)
                break
            except FileExistsError:
                self._break_if_stale(name)
                time.sleep(LOCK_POLL_S)
        try:
            yield
        finally:
            try:
                if self.fs.cat_file(name) == body:
                    self.fs.rm_file(name)
            except FileNotFoundError:
                pass

    def _break_if_stale(self, name: str) -> None:
        try:
            info = self.fs.info(name)
        except FileNotFoundError:
            return
        modified = info.get("LastModified") or info.get("mtime") or info.get("created")
        if hasattr(modified, "timestamp"):
            modified = modified.timestamp()
        if isinstance(modified, (int, float)) and time.time() - modified > LEASE_S:
            try:
                self.fs.rm_file(name)
            except FileNotFoundError:
                pass


def as_root(results: "str | os.PathLike | Root") -> Root:
    return results if isinstance(results, Root) else Root(results)
