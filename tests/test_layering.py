"""The package layering, checked on the import graph (every `import`, including those inside functions).

Low → high: utils, geometry, sim, vision, aspects, perception, actions, graph, agent, learn, train, data, studies,
_reference, cli. A module may import its own package and the packages below it, never one above; and no two modules
import each other, directly or through others (no import cycles), so a lower module never needs a higher one to load.
`_reference` holds alternatives to production code kept for tests and benchmarks: it sits above every library
package it may be an alternative to (it imports them), below the CLI, and no module outside it imports it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

LAYERS = ("utils", "geometry", "sim", "vision", "aspects", "perception", "actions", "graph", "agent", "learn",
          "train", "data", "studies", "_reference", "cli")
ROOT = Path(__file__).resolve().parents[1] / "atgjax"


def _module_name(path: Path, root: Path = ROOT) -> str:
    parts = path.relative_to(root.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, root: Path = ROOT) -> set[str]:
    """Every atgjax module named by an import statement of `path` (relative imports resolved)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    here = _module_name(path, root).split(".")
    package = here if path.name == "__init__.py" else here[:-1]
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == "atgjax")
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            if base.split(".")[0] != "atgjax":
                continue
            out.update(f"{base}.{a.name}" for a in node.names)  # a module, or a name of module `base`
    return out


def _graph() -> nx.DiGraph:
    modules = {_module_name(p): p for p in ROOT.rglob("*.py")}
    g = nx.DiGraph()
    g.add_nodes_from(modules)
    for name, path in modules.items():
        for target in _imports(path):
            while target and target not in modules:  # `from atgjax.a.b import func` -> module atgjax.a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                g.add_edge(name, target)
    return g


def _layer(module: str) -> int | None:
    parts = module.split(".")
    return LAYERS.index(parts[1]) if len(parts) > 1 and parts[1] in LAYERS else None


def test_every_package_is_in_the_layer_list():
    packages = {p.name for p in ROOT.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    packages |= {p.stem for p in ROOT.glob("*.py") if p.stem != "__init__"}
    assert packages - set(LAYERS) == set(), "add new packages to LAYERS (and DEVELOPERS.md)"


def test_no_lower_package_imports_a_higher_one():
    g = _graph()
    upward = sorted(f"{a} -> {b}" for a, b in g.edges
                    if _layer(a) is not None and _layer(b) is not None and _layer(b) > _layer(a))
    assert upward == []


def test_production_code_never_imports_the_references():
    g = _graph()
    into = sorted(f"{a} -> {b}" for a, b in g.edges
                  if b.split(".")[1:2] == ["_reference"] and a.split(".")[1:2] != ["_reference"])
    assert into == []
    assert any(a.startswith("atgjax._reference.") for a, _ in g.edges)  # the package exists and is parsed


def test_no_import_cycles_between_modules():
    g = _graph()
    # the top-level package re-exports a few names; its own edges are not part of the layering
    g.remove_node("atgjax")
    cycles = [c for c in nx.simple_cycles(g) if len(c) > 1]
    assert cycles == [], cycles[:5]


def test_the_checker_sees_function_level_and_relative_imports(tmp_path):
    probe = tmp_path / "atgjax" / "sim" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text("import numpy\ndef f():\n    from atgjax.studies import grid\n    from ..agent import step\n")
    found = _imports(probe, tmp_path / "atgjax")
    assert found == {"atgjax.studies.grid", "atgjax.agent.step"}
