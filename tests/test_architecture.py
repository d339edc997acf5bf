"""The package's architecture, checked from the source: import layers, no cycles, module size.

Every module's imports are read with :mod:`ast` (absolute, relative and function-level ones).
Dependencies point one way::

    cli -> training -> evaluation -> inference -> network / data / io -> errors
    cli -> nnf -> network
    inference -> classical (semi-global matching, the fusion's fourth candidate) -> errors

``network`` imports nothing of ours but ``io`` (atomic writes, normalisation) and ``errors``;
``data`` and ``io`` never import the
product, measurement, training or command-line packages; nothing but ``__main__`` imports
``cli``.  The checks are tried on small synthetic graphs too, so they are known to fail.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_DIR = Path(__file__).resolve().parents[1] / "src" / "deeppruner"
MAX_LINES = 450

# Layer of a module -> layers it may import (besides its own).  "deeppruner" is the top
# __init__ (the public API), "__main__" is ``python -m deeppruner``.
ALLOWED: dict[str, set[str]] = {
    "errors": set(),
    "io": {"errors"},
    "network": {"io", "errors"},
    "data": {"io", "errors"},
    "nnf": {"network", "io", "errors"},
    "classical": {"errors"},
    "inference": {"classical", "network", "data", "io", "errors"},
    "evaluation": {"inference", "classical", "network", "data", "io", "errors"},
    "training": {"evaluation", "inference", "classical", "network", "data", "io", "errors"},
    "serve": {"inference", "classical", "network", "data", "io", "errors"},
    "cli": {"serve", "training", "evaluation", "inference", "classical", "nnf", "network", "data", "io",
            "errors"},
    "deeppruner": {"network", "errors"},
    "__main__": {"cli"},
}


def module_name(path: Path, root: Path = PACKAGE_DIR) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def module_files(root: Path = PACKAGE_DIR) -> dict[str, Path]:
    return {module_name(p, root): p for p in sorted(root.rglob("*.py"))}


def imports_of(name: str, path: Path, known: set[str]) -> set[str]:
    """Our modules that ``name`` (source at ``path``) imports, anywhere in its body."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            found.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.add(sub if sub in known else target)  # `from pkg import module`
    return {m for m in found if m in known}


def import_graph(root: Path = PACKAGE_DIR) -> dict[str, set[str]]:
    files = module_files(root)
    known = set(files)
    return {name: imports_of(name, path, known) - {name} for name, path in files.items()}


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                cycle = visit(nxt)
                if cycle:
                    return cycle
        stack.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            cycle = visit(start)
            if cycle:
                return cycle
    return None


def layer_violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, targets in sorted(graph.items()):
        own = layer(module)
        allowed = ALLOWED.get(own)
        for target in sorted(targets):
            other = layer(target)
            if allowed is None or (other != own and other not in allowed):
                bad.append(f"{module} imports {target} ({own} may import {sorted(allowed or ())})")
    return bad


def test_checks_fail_on_synthetic_graphs():
    cyclic = {"deeppruner.inference.a": {"deeppruner.inference.b"},
              "deeppruner.inference.b": {"deeppruner.inference.c"},
              "deeppruner.inference.c": {"deeppruner.inference.a"}}
    assert find_cycle(cyclic) == ["deeppruner.inference.a", "deeppruner.inference.b",
                                  "deeppruner.inference.c", "deeppruner.inference.a"]
    assert find_cycle({"deeppruner.x": {"deeppruner.x"}}) == ["deeppruner.x", "deeppruner.x"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None
    upward = {"deeppruner.network.model": {"deeppruner.data.base", "deeppruner.errors"},
              "deeppruner.data.base": {"deeppruner.inference.pairs"},
              "deeppruner.training.trainer": {"deeppruner.cli.train"},
              "deeppruner.inference.demo": {"deeppruner.evaluation.metrics"},
              "deeppruner.evaluation.bench": {"deeppruner.inference.optimize", "deeppruner.network.model"}}
    assert len(layer_violations(upward)) == 4
    assert layer_violations({"deeppruner.unknown.x": {"deeppruner.errors"}})


def test_import_parser_sees_relative_and_function_level_imports(tmp_path):
    root = tmp_path / "deeppruner"
    (root / "network").mkdir(parents=True)
    (root / "__init__.py").write_text("")
    (root / "errors.py").write_text("")
    (root / "network" / "__init__.py").write_text("")
    (root / "network" / "model.py").write_text(
        "from ..errors import E\nfrom . import layers\n\ndef f():\n    from deeppruner.cli import main\n")
    (root / "network" / "layers.py").write_text("import deeppruner.network.model\n")
    (root / "cli.py").write_text("")
    graph = import_graph(root)
    assert graph["deeppruner.network.model"] == {"deeppruner.errors", "deeppruner.network.layers", "deeppruner.cli"}
    assert find_cycle(graph) == ["deeppruner.network.layers", "deeppruner.network.model",
                                 "deeppruner.network.layers"]
    assert layer_violations(graph) == [
        "deeppruner.network.model imports deeppruner.cli (network may import ['errors', 'io'])"]


def test_every_module_has_a_known_layer():
    graph = import_graph()
    assert len(graph) > 40
    assert not [m for m in graph if layer(m) not in ALLOWED]


def test_no_import_cycle():
    assert find_cycle(import_graph()) is None


def test_dependencies_point_one_way():
    assert layer_violations(import_graph()) == []


def test_layer_dependencies_are_acyclic():
    graph = import_graph()
    layers: dict[str, set[str]] = {}
    for module, targets in graph.items():
        layers.setdefault(layer(module), set()).update(layer(t) for t in targets if layer(t) != layer(module))
    assert find_cycle(layers) is None


@pytest.mark.parametrize("name", sorted(module_files()))
def test_module_size(name):
    lines = len(module_files()[name].read_text(encoding="utf-8").splitlines())
    assert lines <= MAX_LINES, f"{name} has {lines} lines (at most {MAX_LINES}); split it by concept"
