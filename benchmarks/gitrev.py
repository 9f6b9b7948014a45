"""What the benchmarks that compare against a git revision share: modules as
they were at that revision, and rendered images cached between runs.

``modules_at`` writes each file as ``git show REV:PATH`` gives it into a
scratch package named after the revision and imports it; the imports listed
in ``redirect`` are pointed at the scratch package's copies, so that an old
module calls its own helpers, and every other import is the working tree's.
"""
from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def modules_at(rev: str, files: dict[str, str], redirect: dict[str, str], prefix: str,
               scratch: Path) -> tuple[dict[str, ModuleType], str]:
    """``{name: module}`` of ``files`` (name -> path in the repository) at
    git revision ``rev``, and the revision's short hash. ``redirect`` maps a
    dotted module the files import (``from X import``) to the name in
    ``files`` whose old copy they get instead."""
    sha = subprocess.run(["git", "rev-parse", "--short=12", rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    pkg = f"{prefix}_{sha}"
    where = scratch / pkg
    where.mkdir(parents=True, exist_ok=True)
    (where / "__init__.py").write_text("")
    for name, path in files.items():
        src = subprocess.run(["git", "show", f"{sha}:{path}"], cwd=ROOT, check=True,
                             capture_output=True, text=True).stdout
        for dotted, target in redirect.items():
            src = src.replace(f"from {dotted} import", f"from {pkg}.{target} import")
        out = where / f"{name}.py"
        if not out.exists() or out.read_text() != src:
            out.write_text(src)
    if str(scratch) not in sys.path:
        sys.path.insert(0, str(scratch))
    return {name: importlib.import_module(f"{pkg}.{name}") for name in files}, sha


def cached_images(path: Path, make: Callable[[], list[np.ndarray]]) -> list[np.ndarray]:
    """The images saved at ``path`` (an ``.npz``), else ``make()``'s, saved there."""
    if path.exists():
        with np.load(path) as z:
            return [z[k] for k in sorted(z.files, key=lambda s: int(s[1:]))]
    images = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **{f"i{i}": im for i, im in enumerate(images)})
    return images
