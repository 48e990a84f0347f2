"""Issue 28, item 2: no import circle in the master ``cosim`` nor in the application
``cstr_cosim`` (the folder cosim/cstr), and no private name taken across modules.

Every module is parsed with :mod:`ast` (nothing is imported); the graph holds the imports at
module level and inside functions alike: an import deferred into a function to dodge a circle
is still a circle. What two modules share lives in a module below both."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"cosim": ROOT / "cosim", "cstr_cosim": ROOT / "cosim" / "cstr"}


def modules(package):
    """``{dotted name: path}`` of the package's own modules (not its subpackages' folders of data)."""
    folder = PACKAGES[package]
    out = {}
    for path in sorted(folder.glob("*.py")):
        name = package if path.stem == "__init__" else f"{package}.{path.stem}"
        out[name] = path
    return out


def imports(name, path, known):
    """``[(target module, imported names, line)]`` of every import in the module, resolved to the
    package's own modules (imports of other packages are left out)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    found.append((alias.name, [], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - (node.level - 1)] if node.level > 1 else base
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in known:                       # from . import x: the module x
                    found.append((sub, [], node.lineno))
                elif base in known:
                    found.append((base, [alias.name], node.lineno))
    return found


def graph(package):
    known = modules(package)
    return known, {name: imports(name, path, known) for name, path in known.items()}


def cycle(edges):
    """One import circle as ``[a, b, ..., a]``, or None."""
    state = {}
    stack = []

    def visit(node):
        state[node] = "open"
        stack.append(node)
        for target in sorted({t for t, _, _ in edges.get(node, ())}):
            if target == node:
                continue
            if state.get(target) == "open":
                return stack[stack.index(target):] + [target]
            if target not in state:
                found = visit(target)
                if found:
                    return found
        stack.pop()
        state[node] = "done"
        return None

    for node in sorted(edges):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_import_circle(package):
    _, edges = graph(package)
    found = cycle(edges)
    assert found is None, f"import circle in {package}: " + " -> ".join(found)


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_private_name_imported_across_modules(package):
    _, edges = graph(package)
    taken = [f"{source}:{line} takes {target}.{n}" for source, found in edges.items()
             for target, names, line in found if target != source for n in names if private(n)]
    assert not taken, "private names imported across modules:\n" + "\n".join(taken)


def test_the_graph_sees_deferred_imports():
    """The checker itself: an import inside a function is an edge, a relative import resolves."""
    known, edges = graph("cosim")
    assert "cosim.master" in known and "cosim.system" in known
    assert any(target == "cosim.errors" for target, _, _ in edges["cosim.system"])
    assert cycle({"a": [("b", [], 1)], "b": [("c", [], 2)], "c": [("a", [], 3)]}) == ["a", "b", "c", "a"]
    assert cycle({"a": [("b", [], 1)], "b": []}) is None
