"""Pure functions of arrays and parameters: no paths, no Dask, no globals.

Every stage says its units (px, mm, rad) in its docstring.
"""

import hashlib as _hashlib
import os as _os
from pathlib import Path as _Path


def _numba_cache_dir() -> str:
    """A numba cache folder per state of this package's sources.

    numba's on-disk cache of a jitted function is invalidated only when the
    function's own file changes, not when a jitted function it calls from
    another file does (``classical._track`` calls ``subpixel``): after an
    update the old machine code would run. Keyed by every source file's name,
    size and mtime, a changed file gets a fresh cache.
    """
    root = _Path(__file__).resolve().parent
    h = _hashlib.sha256()
    for p in sorted(root.rglob("*.py")):
        st = p.stat()
        h.update(f"{p.relative_to(root)}:{st.st_size}:{st.st_mtime_ns}".encode())
    base = _Path(_os.environ.get("XDG_CACHE_HOME", _Path.home() / ".cache"))
    return str(base / "stereolaser" / f"numba-{h.hexdigest()[:16]}")


# Only when the user has not chosen, and before anything imports numba.
if "NUMBA_CACHE_DIR" not in _os.environ:
    _os.environ["NUMBA_CACHE_DIR"] = _numba_cache_dir()
