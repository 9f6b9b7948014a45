"""stages/ is layered as the card is: shared helpers, then frame and rig,
then part, then lot; the simulator (render, evaluate) sits on top. No module
imports one of a higher level or of a peer level, and there are no cycles."""

import ast
from pathlib import Path

import stages

ROOT = Path(stages.__file__).resolve().parent

# level of each top-level entry under stages/; peers share a rank.
RANK = {"jit": -1,  # numba's njit, compiled on first call: beneath every kernel
        "camera": 0, "geometry": 0, "filters": 0,
        "frame": 1, "rig": 1, "part": 2, "lot": 3,
        "render": 4, "evaluate": 4}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("stages"):
                out.add(node.module)
                for a in node.names:   # `from stages.lot import charts`
                    out.add(f"{node.module}.{a.name}")
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("stages"))
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module_name(p): p for p in ROOT.rglob("*.py")}
    return {m: {i for i in _imports(p) if i in files} for m, p in files.items()}


def _level(module: str) -> str | None:
    parts = module.split(".")
    if len(parts) < 2:
        return None
    return "render" if parts[1] == "evaluate" else parts[1]   # one simulator level


def test_every_top_level_entry_has_a_level():
    entries = {p.stem for p in ROOT.iterdir()
               if (p.suffix == ".py" and p.stem != "__init__") or (p.is_dir() and (p / "__init__.py").exists())}
    assert entries <= set(RANK), f"no level for {sorted(entries - set(RANK))}"


def test_no_module_imports_a_higher_or_peer_level():
    bad = []
    for mod, deps in _graph().items():
        lm = _level(mod)
        for d in deps:
            ld = _level(d)
            if lm is None or ld is None or ld == lm:
                continue
            if RANK[ld] >= RANK[lm]:
                bad.append(f"{mod} -> {d}")
    assert not bad, "imports against the levels:\n" + "\n".join(sorted(bad))


def test_no_import_cycles():
    g = _graph()
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for d in g[m]:
            if state.get(d) == 1:
                raise AssertionError("cycle: " + " -> ".join(stack + [m, d]))
            if d not in state:
                visit(d, stack + [m])
        state[m] = 2

    for m in g:
        if m not in state:
            visit(m, [])
