"""No import circle in the master ``cosim`` nor in the application ``cstr_cosim`` (the folder
build_scripts/cstr_cosim), no private name taken across modules, and functions that do one job
(at most 50 lines of code, cyclomatic complexity at most 15). Issue 28, items 2 and 4.

Every module is parsed with :mod:`ast` (nothing is imported); the graph holds the imports at
module level and inside functions alike: an import deferred into a function to dodge a circle
is still a circle. What two modules share lives in a module below both (issue 28, item 2)."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = {
    "cosim": ROOT / "cosim",
    "cstr_cosim": ROOT / "build_scripts" / "cstr_cosim",
    "cstr_cosim.fmu_build": ROOT / "build_scripts" / "cstr_cosim" / "fmu_build",
}


def modules(package):
    """``{dotted name: path}`` of the package's own modules (not its subpackages' folders of data)."""
    folder = PACKAGES[package]
    assert (folder / "__init__.py").is_file(), f"{folder} is not the package {package}"
    out = {}
    for path in sorted(folder.glob("*.py")):
        name = package if path.stem == "__init__" else f"{package}.{path.stem}"
        out[name] = path
    return out


def imports(name, path, known):
    """``[(target module, imported names, line)]`` of every import in the module, resolved to the
    package's own modules (imports of other packages are left out), and of every attribute read
    on such a module (``fmi._name`` takes ``_name`` as ``from .fmi import _name`` would)."""
    package = name if path.stem == "__init__" else name.rpartition(".")[0]
    found = []
    aliases = {}  # a local name bound to one of the modules
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name in known:
                    found.append((alias.name, [], node.lineno))
                    if alias.asname:
                        aliases[alias.asname] = alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                base = ".".join(base + ([node.module] if node.module else []))
            else:
                base = node.module
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                if sub in known:  # from . import x: the module x
                    found.append((sub, [], node.lineno))
                    aliases[alias.asname or alias.name] = sub
                elif base in known:
                    found.append((base, [alias.name], node.lineno))
    for node in ast.walk(tree):  # x._name on such a module
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
            found.append((aliases[node.value.id], [node.attr], node.lineno))
    return found


def graph(package):
    known = modules(package)
    return known, {name: imports(name, path, known) for name, path in known.items()}


def circles(edges):
    """The import circles: every strongly connected group of more than one module (Tarjan),
    with the shortest circle ``[a, b, ..., a]`` through each of its modules (one of each)."""
    index, low, stack, on, groups = {}, {}, [], set(), []

    def targets(node):
        return sorted({t for t, _, _ in edges.get(node, ()) if t != node})

    def connect(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on.add(node)
        for target in targets(node):
            if target not in index:
                connect(target)
                low[node] = min(low[node], low[target])
            elif target in on:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            group = []
            while True:
                member = stack.pop()
                on.discard(member)
                group.append(member)
                if member == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(edges):
        if node not in index:
            connect(node)
    found = []
    for group in groups:
        shortest = {}
        for start in group:
            path = path_through(group, targets, start)
            shortest.setdefault(frozenset(zip(path, path[1:])), path)
        found.append((group, sorted(shortest.values(), key=lambda c: (len(c), c))))
    return found


def path_through(group, targets, start):
    """The shortest circle from ``start`` back to it inside the group (breadth first)."""
    inside = set(group)
    previous = {start: None}
    queue = [start]
    for node in queue:
        for target in targets(node):
            if target == start:
                path = [node]
                while previous[path[-1]] is not None:
                    path.append(previous[path[-1]])
                return path[::-1] + [start]
            if target in inside and target not in previous:
                previous[target] = node
                queue.append(target)
    raise AssertionError(group)


def private(name):
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_import_circle(package):
    _, edges = graph(package)
    found = circles(edges)
    assert not found, f"import circles in {package}:\n" + "\n".join(
        f"{len(group)} modules ({', '.join(group)}): " + "; ".join(" -> ".join(c) for c in shortest)
        for group, shortest in found
    )


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_no_private_name_imported_across_modules(package):
    _, edges = graph(package)
    taken = [
        f"{source}:{line} takes {target}.{n}"
        for source, found in edges.items()
        for target, names, line in found
        if target != source
        for n in names
        if private(n)
    ]
    assert not taken, "private names imported across modules:\n" + "\n".join(taken)


def test_no_module_asks_an_instance_for_its_version():
    """Issue 28, item 3: the FMI version stays behind the instance's methods and attributes
    (cosim.fmi.Instance); no module reads a version flag ``inst.fmi3`` (the exchange's step loop
    used to)."""
    found = [
        f"{name}:{node.lineno}"
        for package in PACKAGES
        for name, path in modules(package).items()
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.Attribute) and node.attr == "fmi3"
    ]
    assert not found, "reads of .fmi3: " + ", ".join(found)


def test_the_graph_sees_deferred_imports():
    """The checker itself: an import inside a function is an edge, a relative import resolves."""
    known, edges = graph("cosim")
    assert "cosim.master" in known and "cosim.system" in known
    assert any(target == "cosim.errors" for target, _, _ in edges["cosim.system"])
    assert circles({"a": [("b", [], 1)], "b": [("c", [], 2)], "c": [("a", [], 3)], "d": [("a", [], 4)]}) == [
        (["a", "b", "c"], [["a", "b", "c", "a"]])
    ]
    assert circles({"a": [("b", [], 1)], "b": [], "c": [("c", [], 2)]}) == []


MAX_LINES = 50  # a function's lines of code, from its ``def`` to its last line, its docstring left out
MAX_COMPLEXITY = 15  # McCabe, counted as ruff's C901 counts it (pyproject: max-complexity)


def functions(package):
    """``[(qualified name, ast node)]`` of every function and method of the package's modules,
    nested ones too (``outer.inner``)."""
    out = []

    def visit(node, prefix):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                out.append((f"{prefix}.{child.name}", child))
                visit(child, f"{prefix}.{child.name}")
            elif isinstance(child, ast.ClassDef):
                visit(child, f"{prefix}.{child.name}")
            else:
                visit(child, prefix)

    for name, path in modules(package).items():
        visit(ast.parse(path.read_text(), str(path)), name)
    return out


def complexity(function):
    """McCabe's cyclomatic complexity of a function as ruff (C901) counts it: 1, plus 1 per
    ``if``/``elif``, ``for``, ``while``, ``except``, ``match`` case, ``try``'s ``else`` and
    nested ``def`` (whose body counts in); ``and``/``or`` and comprehensions count nothing."""

    def count(stmts):
        n = 0
        for s in stmts:
            if isinstance(s, (ast.If, ast.For, ast.AsyncFor, ast.While)):
                n += 1 + count(s.body) + count(s.orelse)
            elif isinstance(s, (ast.With, ast.AsyncWith, ast.ClassDef)):
                n += count(s.body)
            elif isinstance(s, (ast.Try, ast.TryStar)):
                n += count(s.body) + (1 if s.orelse else 0) + count(s.orelse) + count(s.finalbody)
                n += sum(1 + count(h.body) for h in s.handlers)
            elif isinstance(s, ast.Match):
                n += sum(1 + count(c.body) for c in s.cases)
            elif isinstance(s, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n += 1 + count(s.body)
        return n

    return 1 + count(function.body)


def length(function):
    """Lines from the ``def`` to the end, but the docstring (``simulate``'s documents 20 keywords)."""
    lines = function.end_lineno - function.lineno + 1
    first = function.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        lines -= first.end_lineno - first.lineno + 1
    return lines


@pytest.mark.parametrize("package", sorted(PACKAGES))
def test_functions_do_one_job(package):
    """No function over MAX_LINES lines of code nor over MAX_COMPLEXITY."""
    found = functions(package)
    long = {name: length(f) for name, f in found if length(f) > MAX_LINES}
    assert not long, f"functions over {MAX_LINES} lines: " + ", ".join(f"{n} ({k})" for n, k in sorted(long.items()))
    tangled = {name: complexity(f) for name, f in found if complexity(f) > MAX_COMPLEXITY}
    assert not tangled, f"functions over complexity {MAX_COMPLEXITY}: " + ", ".join(
        f"{n} ({k})" for n, k in sorted(tangled.items())
    )


CHECKER_SAMPLE = '''
def f(x):
    """Doc."""
    if x and x > 1:                     # 1 (and: 0)
        return 1
    elif x:                             # 1
        pass
    for i in [j for j in x if j]:       # 1 (the comprehension: 0)
        while i:                        # 1
            i -= 1
    try:
        pass
    except ValueError:                  # 1
        pass
    except TypeError:                   # 1
        pass
    else:                               # 1
        pass

    def g():                            # 1
        if x:                           # 1
            pass
    with open(x):
        if x:                           # 1
            pass
    return g
'''


def test_the_checker_counts_lines_and_complexity():
    """The checker itself, on code whose counts are known, and on the real tree."""
    f = ast.parse(CHECKER_SAMPLE).body[0]
    assert (length(f), complexity(f)) == (24, 11)  # 25 lines, the one-line docstring left out
    names = dict(functions("cosim"))
    assert "cosim.exchange.Exchange._loop.loop" in names and "cosim.ssp.load_system" in names
    simulate = names["cosim.master.simulate"]  # 22 lines of code (9 of them its signature) and 82 of docstring
    assert simulate.end_lineno - simulate.lineno + 1 > 90 and length(simulate) < 30
