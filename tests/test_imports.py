"""Every module of sb3_quadq imports on its own, and no modules of the package import each other (directly or in a cycle)."""

import ast
import itertools
import json
import pkgutil
import subprocess
import sys
from collections import deque
from pathlib import Path

import sb3_quadq

PACKAGE = "sb3_quadq"
PACKAGE_DIR = Path(sb3_quadq.__file__).resolve().parent

# Imports each module named in argv[1] with no module of the package loaded before it (the third-party ones stay:
# one interpreter instead of one per module, which would pay torch's import each time).
IMPORT_EACH_ALONE = """
import importlib, importlib.util, json, sys, traceback
origin = importlib.util.find_spec("sb3_quadq").origin  # the package these imports load, found without importing it
failures = {}
for name in json.loads(sys.argv[1]):
    for loaded in [m for m in sys.modules if m == "sb3_quadq" or m.startswith("sb3_quadq.")]:
        del sys.modules[loaded]
    try:
        importlib.import_module(name)
    except Exception:
        failures[name] = traceback.format_exc()
print(json.dumps({"origin": origin, "failures": failures}))
"""


def package_modules(package: str, package_dir: Path) -> dict[str, tuple[Path, bool]]:
    """Every module of the package: its source file and whether it is a package.

    ``pkgutil.walk_packages`` without its imports (it imports each subpackage to find its folder): listing the modules
    must not depend on their importing, and works on any folder.
    """
    modules = {package: (package_dir / "__init__.py", True)}
    folders = [(package, package_dir)]
    while folders:
        prefix, folder = folders.pop()
        for info in pkgutil.iter_modules([str(folder)], prefix=f"{prefix}."):
            leaf = info.name.rpartition(".")[2]
            if info.ispkg:
                modules[info.name] = (folder / leaf / "__init__.py", True)
                folders.append((info.name, folder / leaf))
            else:
                modules[info.name] = (folder / f"{leaf}.py", False)
    return dict(sorted(modules.items()))


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")  # fmt: skip


def _runtime_imports(tree: ast.AST):
    """The import statements anywhere in the module (functions included), except those only a type checker runs."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        if isinstance(node, ast.If) and _is_type_checking(node.test):
            stack.extend(node.orelse)
            continue
        stack.extend(ast.iter_child_nodes(node))


def import_graph(package: str, package_dir: Path) -> dict[str, dict[str, str]]:
    """Module -> {module of the package it imports: where ("path:line")}."""
    modules = package_modules(package, package_dir)
    graph: dict[str, dict[str, str]] = {}
    for name, (path, is_package) in modules.items():
        current_package = name if is_package else name.rpartition(".")[0]
        edges = graph.setdefault(name, {})
        for node in _runtime_imports(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            else:
                base = node.module or ""
                if node.level:  # relative: from the package of this module, up level - 1
                    parts = current_package.split(".")
                    anchor = ".".join(parts[: len(parts) - node.level + 1])
                    base = f"{anchor}.{base}" if base else anchor
                # "from a import b" imports the module a.b if there is one, else the name b of module a.
                targets = [f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names]
            for target in targets:
                while target and target not in modules:  # "import a.b.x" with x not a module of ours: a.b
                    target = target.rpartition(".")[0]
                if target and target != name:
                    edges.setdefault(target, f"{path.relative_to(package_dir.parent)}:{node.lineno}")
    return graph


def _strongly_connected(graph: dict[str, dict[str, str]]) -> list[list[str]]:
    """Tarjan's strongly connected components."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in graph.get(node, {}):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            components.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return components


def _shortest_cycle(graph: dict[str, dict[str, str]], start: str, members: set[str]) -> list[str]:
    """The shortest path start -> ... -> start inside the component (breadth first)."""
    parents: dict[str, str] = {}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        for target in sorted(graph[node]):
            if target == start:
                path = [node]
                while path[-1] != start:
                    path.append(parents[path[-1]])
                return [*reversed(path), start]
            if target in members and target not in parents:
                parents[target] = node
                queue.append(target)
    raise AssertionError(f"{start} is on no cycle")


def import_cycles(graph: dict[str, dict[str, str]]) -> list[list[str]]:
    """One cycle per module that is on one (the shortest through it), each once whatever module it is read from."""
    cycles, seen = [], set()
    for component in _strongly_connected(graph):
        if len(component) < 2:
            continue
        for start in component:
            cycle = _shortest_cycle(graph, start, set(component))
            key = frozenset(itertools.pairwise(cycle))
            if key not in seen:
                seen.add(key)
                cycles.append(cycle)
    return cycles


def describe(cycle: list[str], graph: dict[str, dict[str, str]]) -> str:
    return cycle[0] + "".join(f" -> {b} ({graph[a][b]})" for a, b in itertools.pairwise(cycle))


def test_every_module_imports_alone():
    names = sorted(package_modules(PACKAGE, PACKAGE_DIR))
    assert set(names) == {PACKAGE} | {info.name for info in pkgutil.walk_packages(sb3_quadq.__path__, f"{PACKAGE}.")}
    result = subprocess.run([sys.executable, "-c", IMPORT_EACH_ALONE, json.dumps(names)], capture_output=True, text=True,
                            cwd=PACKAGE_DIR.parent, timeout=600)  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    outcome = json.loads(result.stdout.strip().splitlines()[-1])
    assert Path(outcome["origin"]).resolve() == PACKAGE_DIR / "__init__.py"  # this tree's package, not an installed one
    assert outcome["failures"] == {}, "\n".join(f"{name}:\n{error}" for name, error in outcome["failures"].items())


def test_cycle_detection_on_a_small_package(tmp_path):
    package_dir = tmp_path / "pkg"
    (package_dir / "sub").mkdir(parents=True)
    files = {
        "__init__.py": "from pkg.a import x\n",
        "a.py": "import os\nfrom pkg import b\nx = 1\n",
        "b.py": "def f():\n    from .sub import c\n",  # deferred into a function: still a cycle
        "sub/__init__.py": "",
        "sub/c.py": "import pkg.a\nfrom .. import d\n",
        "d.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import a\n",  # a type checker's only
    }
    for name, text in files.items():
        (package_dir / name).write_text(text)
    graph = import_graph("pkg", package_dir)
    assert graph == {"pkg": {"pkg.a": "pkg/__init__.py:1"}, "pkg.a": {"pkg.b": "pkg/a.py:2"},
                     "pkg.b": {"pkg.sub.c": "pkg/b.py:2"}, "pkg.sub": {},
                     "pkg.sub.c": {"pkg.a": "pkg/sub/c.py:1", "pkg.d": "pkg/sub/c.py:2"}, "pkg.d": {}}  # fmt: skip
    cycles = import_cycles(graph)
    assert cycles == [["pkg.a", "pkg.b", "pkg.sub.c", "pkg.a"]]
    assert describe(cycles[0], graph) == ("pkg.a -> pkg.b (pkg/a.py:2) -> pkg.sub.c (pkg/b.py:2) -> pkg.a (pkg/sub/c.py:1)")
    del graph["pkg.sub.c"]["pkg.a"]
    assert import_cycles(graph) == []


def test_no_import_cycles():
    # The imports go one way (compare -> report -> matrix, ...); a cycle deferred into a function counts as well.
    graph = import_graph(PACKAGE, PACKAGE_DIR)
    cycles = [describe(cycle, graph) for cycle in import_cycles(graph)]
    print("\n".join(cycles))
    assert not cycles, "import cycles in sb3_quadq:\n" + "\n".join(cycles)
