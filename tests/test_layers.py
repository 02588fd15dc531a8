"""The package layers: every import points down, and no modules import each other in a cycle.

A package may import its own modules and any package of a lower layer, never one of its own
layer or above. Function-level imports count too: hiding an import inside a function does not
change the dependency.
"""

from __future__ import annotations

import ast
from pathlib import Path

import flightrl

# Higher numbers sit above lower ones. atomic (file writes) imports no other flightrl module;
# the other foundation modules import only atomic.
LAYERS = {
    "cli": 8,
    "training": 7,
    "evaluation": 6,
    "logs": 5,
    "envs": 4,
    "agents": 4,
    "viz": 3,
    "manoeuvres": 2,
    "sim": 2,
    "control": 1,
    "frames": 0,
    "atomic": -1,
    "flightlog": 0,
}

ROOT = Path(flightrl.__file__).resolve().parent

# Edges still to remove (each one must still exist, so this list can only shrink).
PENDING: set[str] = set()


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out["flightrl" + "".join("." + p for p in parts)] = path
    return out


def _imports(path: Path, modules: dict[str, Path]) -> set[str]:
    """The flightrl modules that `path` imports, at any level of the file."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        found |= {n for n in names if n in modules and n.startswith("flightrl.")}
    return found


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_module_has_a_layer():
    unknown = {_layer(m) for m in _modules()} - set(LAYERS) - {None}
    assert not unknown, f"packages with no layer in LAYERS: {sorted(unknown)}"


def test_imports_point_down():
    modules = _modules()
    bad = []
    for mod, path in modules.items():
        src = _layer(mod)
        if src is None:  # flightrl/__init__.py registers the envs
            continue
        for dep in _imports(path, modules):
            dst = _layer(dep)
            if dst is None or dst == src:
                continue
            if LAYERS[dst] >= LAYERS[src] and f"{mod} -> {dep}" not in PENDING:
                bad.append(f"{mod} -> {dep} ({src} {LAYERS[src]} -> {dst} {LAYERS[dst]})")
    assert not bad, "imports that point up or sideways:\n" + "\n".join(bad)


def test_no_import_cycles():
    modules = _modules()
    graph = {m: {d for d in _imports(p, modules)
                 if d != m and _layer(d) is not None and f"{m} -> {d}" not in PENDING}
             for m, p in modules.items() if _layer(m) is not None}
    # A package's __init__ importing its own modules is not a cycle of theirs: drop the
    # module -> its own package edges (a submodule importing "flightrl.pkg" runs __init__ first).
    for m, deps in graph.items():
        deps -= {d for d in deps if m.startswith(d + ".")}
    state: dict[str, int] = {}
    cycles = []

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack + [d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_pending_edges_still_exist():
    modules = _modules()
    edges = {f"{m} -> {d}" for m, p in modules.items() for d in _imports(p, modules)}
    assert not PENDING - edges, f"remove these from PENDING: {sorted(PENDING - edges)}"
