"""Which parts of the icenav package a piece of example code uses.

The tutorial notebook and the README's library example must keep to the public namespace,
``icenav.__all__``: a user copying them should never need an internal module. Used by
``test_notebook.py`` and ``test_readme.py`` (imported as ``from api_check import ...``).
"""

from __future__ import annotations

import ast

import icenav

PUBLIC = frozenset(icenav.__all__)


def _scan(source: str) -> tuple[set[str], list[str]]:
    """(names taken from the icenav namespace, problems) of Python ``source``."""
    tree = ast.parse(source)
    lines = source.splitlines()
    modules = {"icenav"}  # the names bound to the icenav package: icenav, and its aliases
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules.update(a.asname or a.name for a in node.names if a.name == "icenav")
            modules.update("icenav" for a in node.names
                           if a.name.startswith("icenav.") and a.asname is None)
    used: set[str] = set()
    problems: list[str] = []
    for node in ast.walk(tree):
        line = getattr(node, "lineno", 0)
        where = f"line {line} ({lines[line - 1].strip()!r})" if line else "?"
        if isinstance(node, ast.Import):
            problems += [f"{where}: import {a.name}: a submodule, not the public namespace"
                         for a in node.names if a.name.startswith("icenav.")]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if base.startswith("icenav."):
                problems.append(f"{where}: from {base} import ...: a submodule, not the public "
                                "namespace")
            elif base == "icenav":
                for alias in node.names:
                    used.add(alias.name)
                    if alias.name not in PUBLIC:
                        problems.append(f"{where}: from icenav import {alias.name}: not in "
                                        "icenav.__all__")
        elif (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
              and node.value.id in modules):
            used.add(node.attr)
            if node.attr not in PUBLIC:
                problems.append(f"{where}: {node.value.id}.{node.attr}: not in icenav.__all__")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name)
              and node.func.id == "getattr" and len(node.args) >= 2
              and isinstance(node.args[0], ast.Name) and node.args[0].id in modules):
            name = node.args[1]
            if isinstance(name, ast.Constant) and isinstance(name.value, str):
                used.add(name.value)
                if name.value not in PUBLIC:
                    problems.append(f"{where}: getattr(icenav, {name.value!r}): not in "
                                    "icenav.__all__")
            else:
                problems.append(f"{where}: getattr(icenav, ...) with a computed name")
    return used, problems


def icenav_names_used(source: str) -> set[str]:
    """The names ``source`` takes from the icenav namespace (``icenav.<name>``, through any alias
    of the package, ``from icenav import <name>``, ``getattr(icenav, "<name>")``)."""
    return _scan(source)[0]


def api_problems(source: str) -> list[str]:
    """Every use of icenav in ``source`` outside its public namespace, with its line: submodule
    imports (``import icenav.x``, ``from icenav.x import ...``) and names not in
    ``icenav.__all__``. Empty when the code keeps to the public API."""
    return _scan(source)[1]
