"""Every package the code imports is declared in pyproject.toml, so that a
fresh ``pip install .`` runs every command (a module that arrives only as a
dependency of another package may vanish with that package's next release)."""
from __future__ import annotations

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("flows", "stages", "storage", "schemas")
#: The design card's stack: declared whether or not a module imports it today.
CARD = ("dask", "numpy", "zarr", "opencv-python-headless", "open3d", "scikit-learn", "pandas",
        "pyarrow", "typer", "numba")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def declared() -> set[str]:
    doc = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return {_norm(re.split(r"[\s\[<>=!~;]", req, maxsplit=1)[0])
            for req in doc["project"]["dependencies"]}


def imported() -> dict[str, set[str]]:
    """Top-level third-party module -> the files importing it."""
    found: dict[str, set[str]] = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                else:
                    continue
                for name in names:
                    top = name.split(".")[0]
                    if top not in sys.stdlib_module_names and top not in PACKAGES:
                        found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_imported_package_is_declared():
    dists = importlib.metadata.packages_distributions()
    have = declared()
    missing = {}
    for module, files in sorted(imported().items()):
        providers = {_norm(d) for d in dists.get(module, [])}
        if not providers & have:
            missing[module] = (sorted(providers) or ["<not installed>"], sorted(files)[:3])
    assert not missing, f"imported but not declared in pyproject.toml: {missing}"


def test_the_scan_sees_the_imports_it_must():
    # The scan itself: modules known to be imported (at the top or inside a
    # function) are found, so an empty scan cannot pass the test above.
    found = imported()
    for module in ("numpy", "zarr", "tqdm", "scipy", "joblib", "sklearn", "open3d"):
        assert module in found, module


def test_the_card_packages_stay_declared():
    assert not set(map(_norm, CARD)) - declared()
