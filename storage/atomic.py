"""The two ways a result appears on disk whole or not at all.

``atomic_file``: a file is written to a temporary name beside its
destination and renamed over it. ``replace_tree``: a folder built under a
staging name is swapped in for its final one (an older one is moved aside
first, since a folder cannot be renamed over a non-empty one, then dropped).
"""
from __future__ import annotations

import os
import shutil
import tempfile
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


@contextmanager
def atomic_file(path: str | os.PathLike, mode: int = 0o644) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends without
    error it is given ``mode`` and renamed to ``path``, else removed."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, mode)  # mkstemp makes it private; results are not
        os.replace(tmp, target)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_file(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def replace_tree(staging: str | os.PathLike, final: str | os.PathLike,
                 aside: str | os.PathLike | None = None) -> Path:
    """Move the folder ``staging`` to ``final``, replacing an older one.

    ``aside`` is where the old folder goes before it is removed (default: a
    hidden name beside ``final``).
    """
    staging, final = Path(staging), Path(final)
    if final.exists():
        old = Path(aside) if aside else final.parent / f".old-{final.name}-{uuid.uuid4().hex[:8]}"
        os.replace(final, old)
        os.replace(staging, final)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(staging, final)
    return final
