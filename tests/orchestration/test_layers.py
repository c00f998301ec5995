"""The layers of flexarm.orchestration import downwards only, and no module imports itself in a cycle.

Every import of a flexarm module is read from the sources (function-level imports included), so a
cycle or an upward import fails here before it can surprise a user at import time.
"""
import ast
from pathlib import Path

import pytest

import flexarm.fmus
import flexarm.orchestration

ORCHESTRATION = Path(flexarm.orchestration.__file__).resolve().parent
FMUS = Path(flexarm.fmus.__file__).resolve().parent
#: Rank of each layer: a module may import its own layer and those of lower rank. Layers of the same
#: rank (studies and interop; cosim and packaging) do not import each other.
RANKS = {"errors": 0, "cosim": 1, "packaging": 1, "engines": 2, "studies": 3, "interop": 3, "cli": 4}
#: FMU sources that live beside the orchestration code but run inside an FMU.
FMU_SOURCES = {"flexarm.orchestration.packaging.stand_ins.loop_models"}


def module_name(path: Path, root: Path, package: str) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join([package, *parts])


def sources():
    for root, package in ((ORCHESTRATION, "flexarm.orchestration"), (FMUS, "flexarm.fmus")):
        for path in sorted(root.rglob("*.py")):
            name = module_name(path, root, package)
            if name not in FMU_SOURCES and "arm_terms" not in path.parts:
                yield name, path


def imported(name: str, path: Path):
    """The flexarm modules that module `name` imports (relative imports resolved)."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            found.add(base)
            found.update(f"{base}.{alias.name}" for alias in node.names)
    modules = dict(sources())
    return {m for m in found if m in modules and m != name}


GRAPH = {name: imported(name, path) for name, path in sources()}


def layer(module: str) -> str:
    parts = module.split(".")
    return parts[2] if parts[1] == "orchestration" and len(parts) > 2 else parts[1]


def test_the_graph_is_read():
    assert "flexarm.orchestration.cosim.master" in GRAPH["flexarm.orchestration.engines.runner"]
    assert "flexarm.fmus.base" in GRAPH["flexarm.fmus.plant.slave"]      # a relative import


@pytest.mark.parametrize("module", sorted(m for m in GRAPH if m.startswith("flexarm.orchestration.")
                                          and layer(m) in RANKS))
def test_imports_go_down_the_layers(module):
    own = layer(module)
    for target in GRAPH[module]:
        if target.startswith("flexarm.fmus") or target == "flexarm.orchestration":
            continue
        other = layer(target)
        assert other == own or RANKS[other] < RANKS[own], f"{module} imports {target} ({own} -> {other})"


def test_fmus_never_import_orchestration():
    for module, targets in GRAPH.items():
        if module.startswith("flexarm.fmus"):
            assert not [t for t in targets if t.startswith("flexarm.orchestration")], module


def test_no_import_cycle():
    state = {}

    def visit(module, trail):
        state[module] = "open"
        for target in sorted(GRAPH[module]):
            if target.rsplit(".", 1)[0] == module or module.startswith(target + "."):
                continue          # a package importing its own submodule, or a module its package
            if state.get(target) == "open":
                cycle = trail[trail.index(target):] + [target]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if target not in state:
                visit(target, trail + [target])
        state[module] = "done"

    for module in sorted(GRAPH):
        if module not in state:
            visit(module, [module])
