"""Run the ``stereolaser`` command line and SIGKILL the process at a chosen
rename: ``python killer.py N before|after ARGS...``.

Every result the pipeline writes becomes visible by an ``os.replace`` (zarr
chunk writes, staged stores renamed into place, Parquet and PNG files), so
killing just before or just after the N-th one reaches every state a
crash can leave. ``python killer.py count ARGS...`` prints how many renames
an uninterrupted run makes (on stderr, last line). Only the tests use this.
"""
from __future__ import annotations

import os
import signal
import sys
import threading

_real_replace = os.replace
_calls = 0
_lock = threading.Lock()


def main() -> None:
    mode = sys.argv[1]
    if mode == "count":
        target, when, args = None, None, sys.argv[2:]
    else:
        target, when, args = int(mode), sys.argv[2], sys.argv[3:]

    def replace(src, dst, *a, **k):
        global _calls
        with _lock:  # zarr renames its chunks from a thread pool
            _calls += 1
            n = _calls
        if n == target and when == "before":
            os.kill(os.getpid(), signal.SIGKILL)
        out = _real_replace(src, dst, *a, **k)
        if n == target and when == "after":
            os.kill(os.getpid(), signal.SIGKILL)
        return out

    os.replace = replace
    from flows.cli import app
    try:
        app(args)
    except SystemExit:
        pass
    finally:
        print(f"renames {_calls}", file=sys.stderr)


if __name__ == "__main__":
    main()
