"""The code version that every result records (profile stores, goldens,
``run_key``): a new version makes older results stale for ``reprocess``."""
from __future__ import annotations

import importlib.metadata


def code_version() -> str:
    """The installed package's version (``0+unknown`` when not installed)."""
    try:
        return importlib.metadata.version("stereolaser")
    except importlib.metadata.PackageNotFoundError:
        return "0+unknown"
