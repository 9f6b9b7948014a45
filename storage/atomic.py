"""The two ways a result appears on disk whole or not at all.

``atomic_file``: a file is written to a temporary name beside its
destination and renamed over it. ``replace_tree``: a folder built under a
staging name is swapped in for its final one (an older one is moved aside
first, since a folder cannot be renamed over a non-empty one, then dropped).
"""
from __future__ import annotations

import os
import shutil
import signal
import tempfile
import threading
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


class interrupts_deferred:
    """Hold Ctrl-C (SIGINT) until the block ends, then raise it.

    Zarr runs a write's I/O on its own event-loop thread while the caller
    waits. A ``KeyboardInterrupt`` raised in that wait leaves the write
    going on: the caller's clean-up removes the staged folder and the write
    makes it again, so a staged store outlives the run. Writes the main
    thread makes into a staged store go inside this block, so an interrupt
    lands between writes, where the clean-up sees everything there is.
    Off the main thread (where no SIGINT is delivered) it does nothing.
    """

    def __enter__(self) -> "interrupts_deferred":
        self._held: list[int] = []
        self._previous = None
        if (threading.current_thread() is threading.main_thread()
                and signal.getsignal(signal.SIGINT) is not signal.SIG_IGN):
            # (An ignored SIGINT, as under ``nohup ... &``, stays ignored.)
            self._previous = signal.signal(signal.SIGINT, lambda sig, frame: self._held.append(sig))
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is None:
            return
        signal.signal(signal.SIGINT, self._previous)
        if self._held:  # raised even over an error under way: the user asked to stop
            if callable(self._previous):
                self._previous(signal.SIGINT, None)
            else:  # SIG_DFL: what the caller asked for
                signal.raise_signal(signal.SIGINT)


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
