"""The package's layers: no import cycle among its modules.

Every `import` and `from ... import` in hamr_cosim/ (at module level or inside a function: both run
sooner or later) is an edge from the importing module to the imported one; importing `a.b.c` also
runs `a/__init__.py` and `a/b/__init__.py`, so those are edges too.  A cycle is a strongly connected
component of more than one module (Tarjan's algorithm).  The check reads the source (ast), so it
sees the imports a test run would not execute."""

import ast
from pathlib import Path

import hamr_cosim

PACKAGE_DIR = Path(hamr_cosim.__file__).parent


def module_names() -> dict[str, Path]:
    out = {}
    for path in PACKAGE_DIR.rglob("*.py"):
        parts = ("hamr_cosim", *path.relative_to(PACKAGE_DIR).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _targets(module: str, path: Path, node: ast.AST, modules: dict[str, Path]) -> set[str]:
    """The package's modules an import statement runs (the module itself excluded)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:  # relative: from the importing module's package
            package = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
            base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
    out = set()
    for name in names:
        while name and name not in modules:  # an attribute of a module: the module
            name = name.rpartition(".")[0]
        if not name.startswith("hamr_cosim"):
            continue
        parts = name.split(".")
        for k in range(2, len(parts) + 1):  # the parent packages' __init__ run first
            target = ".".join(parts[:k])
            own_package = module == target or module.startswith(target + ".")
            if target in modules and not own_package:
                out.add(target)
    return out


def import_graph() -> dict[str, set[str]]:
    modules = module_names()
    graph = {}
    for module, path in modules.items():
        graph[module] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                graph[module] |= _targets(module, path, node, modules)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan), iteratively."""
    index, low, on_stack, stack, found, counter = {}, {}, set(), [], [], 0
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        found.append(sorted(component))
    return found


def test_the_cycle_finder_finds_a_cycle_and_only_real_ones():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set(), "e": {"d"}, "f": {"f"}}
    assert cycles(graph) == [["a", "b", "c"]]


def test_the_import_graph_sees_function_level_and_parent_package_imports():
    graph = import_graph()
    assert len(graph) > 80
    # hamr_cosim/trial.py imports the master and the recorder at module level
    assert {"hamr_cosim.cosim", "hamr_cosim.cosim.master", "hamr_cosim.viz", "hamr_cosim.viz.recorder"} <= graph["hamr_cosim.trial"]
    # cli.py imports its commands' modules inside the functions
    assert "hamr_cosim.trial" in graph["hamr_cosim.cli"]


def test_no_import_cycle_among_the_package_s_modules():
    found = cycles(import_graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)
