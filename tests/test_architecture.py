"""The shape of the house: every import inside icenav (module level or inside a function) points
to the same layer or one below, and no modules import each other in a circle."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "icenav"

#: Layers from the ground floor up; a module may import its own layer and those below.
LAYERS = [
    ("icenav._version", "icenav._kernel_cache", "icenav._lazy", "icenav.errors", "icenav.config",
     "icenav.streams", "icenav.atomic"),
    ("icenav.ocean",),
    ("icenav.planning",),
    ("icenav.guidance",),
    ("icenav.simulation",),
    ("icenav.report", "icenav.outputs"),
    ("icenav.mission",),
    ("icenav.experiment",),
    ("icenav.parallel",),
    ("icenav.app",),
    ("icenav.cli",),
]


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in PACKAGE.rglob("*.py")}


def layer(module: str) -> int:
    for rank, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    raise AssertionError(f"{module} is in no layer: add it to LAYERS")


def imports(module: str) -> set[str]:
    """The icenav modules ``module`` imports (``from pkg import name`` of a submodule counts as
    importing the submodule)."""
    path = MODULES[module]
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.startswith("icenav"))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1]
                                + ([base] if base else []))
            if not base.startswith("icenav"):
                continue
            for alias in node.names:
                candidate = f"{base}.{alias.name}"
                found.add(candidate if candidate in MODULES else base)
    return {m for m in found if m in MODULES and m != module}


GRAPH = {m: imports(m) for m in MODULES}


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "icenav"))
def test_imports_point_down(module):
    upward = sorted(target for target in GRAPH[module]
                    if target == "icenav" or layer(target) > layer(module))
    assert not upward, f"{module} (layer {layer(module)}) imports a higher layer: {upward}"


def test_nothing_imports_the_public_api_module():
    assert not [m for m, targets in GRAPH.items() if "icenav" in targets]


def test_no_import_circles():
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles: list[list[str]] = []

    def visit(node: str) -> None:  # Tarjan's strongly connected components
        index[node] = low[node] = len(index)
        stack.append(node)
        for target in GRAPH[node]:
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                top = stack.pop()
                component.append(top)
                if top == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for module in sorted(GRAPH):
        if module not in index:
            visit(module)
    assert not circles, f"import circles: {circles}"


def test_the_graph_is_read():
    """The import parser sees the known arrows (so the tests above cannot pass vacuously)."""
    assert "icenav.ocean.sources" in GRAPH["icenav.mission.resolved"]
    assert "icenav.app" in GRAPH["icenav.cli"]
    assert "icenav.ocean.files" in GRAPH["icenav.ocean.sources"]  # a function-local import
    assert "icenav.streams" in GRAPH["icenav.simulation.montecarlo"]
