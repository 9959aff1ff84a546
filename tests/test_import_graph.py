"""The architecture as an import graph: layers import downward only, no cycles anywhere.

Every ``import`` counts, at module level or inside a function (a deferred import is still a
dependency). companion's layers, bottom to top: control (pure) < link < flight < evaluation < the
CLI modules at the top of the package. The plant and the companion never import each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("companion", "sitl_plant")
COMPANION_LAYERS = {"control": 0, "profiles": 0, "link": 1, "flight": 2, "evaluation": 3}
TOP_RANK = 4


def module_names(root: Path = ROOT) -> dict[str, Path]:
    """Dotted module name -> file, for every module of the two packages."""
    names = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            parts = list(path.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            names[".".join(parts)] = path
    return names


def imports_of(path: Path, name: str, known: set[str]) -> set[str]:
    """The project modules that ``path`` (module ``name``) imports, anywhere in the file."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            # `from pkg import mod` depends on pkg.mod when that is a module, else on pkg
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base
                       for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:   # `import a.b.c` of a name inside a.b
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    names = module_names(root)
    known = set(names)
    return {name: imports_of(path, name, known) for name, path in names.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def companion_rank(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return 0              # the package itself (its __init__ imports nothing)
    return COMPANION_LAYERS.get(parts[1], TOP_RANK)


@pytest.fixture(scope="module")
def graph() -> dict[str, set[str]]:
    return import_graph()


def test_the_checker_finds_a_planted_cycle_and_nothing_in_a_chain():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": {"c"}, "c": set()}) == []


def test_the_checker_sees_deferred_and_relative_imports(tmp_path):
    pkg = tmp_path / "companion"
    (pkg / "control").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "control" / "__init__.py").write_text("")
    (pkg / "control" / "a.py").write_text("def f():\n    from companion.flight import b\n")
    (pkg / "flight").mkdir()
    (pkg / "flight" / "__init__.py").write_text("")
    (pkg / "flight" / "b.py").write_text("from ..control import a\n")
    (tmp_path / "sitl_plant").mkdir()
    (tmp_path / "sitl_plant" / "__init__.py").write_text("")
    planted = import_graph(tmp_path)
    assert planted["companion.control.a"] == {"companion.flight.b"}
    assert planted["companion.flight.b"] == {"companion.control.a"}
    assert cycles(planted) == [["companion.control.a", "companion.flight.b"]]


def test_no_import_cycles_in_the_project(graph):
    assert cycles(graph) == []


def test_plant_and_companion_never_import_each_other(graph):
    crossing = [(m, t) for m, targets in graph.items() for t in targets
                if m.split(".")[0] != t.split(".")[0]]
    assert crossing == []


def test_companion_layers_import_downward_only(graph):
    upward = [(m, t) for m, targets in graph.items() if m.startswith("companion")
              for t in targets if companion_rank(t) > companion_rank(m)]
    assert upward == []


def test_every_companion_module_sits_in_a_layer(graph):
    loose = [m for m in graph if m.startswith("companion.")
             and companion_rank(m) == TOP_RANK and m not in
             ("companion.cli", "companion.demo", "companion.__main__")]
    assert loose == []


def test_the_companion_does_not_reach_into_the_plants_files():
    """Beyond imports: no companion module locates the plant's package or its files (its
    scenario TOMLs, say) — the only mention of ``sitl_plant`` in code, outside docstrings, is
    the process shell that runs ``python -m sitl_plant`` (companion.link.plant_process)."""
    mentions = []
    for name, path in module_names().items():
        if not name.startswith("companion"):
            continue
        tree = ast.parse(path.read_text(), str(path))
        docstrings = {id(node.value) for node in ast.walk(tree)   # any bare string statement
                      if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)}
        for node in ast.walk(tree):
            if (isinstance(node, ast.Constant) and isinstance(node.value, str)
                    and "sitl_plant" in node.value and id(node) not in docstrings):
                mentions.append((name, node.lineno, node.value[:40]))
    assert [m for m in mentions if m[0] != "companion.link.plant_process"] == []
    assert any(m[2] == "sitl_plant" for m in mentions)    # the checker sees `-m sitl_plant`
