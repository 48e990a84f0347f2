"""Issue 28, item 6: the tools that hold the style, and the public API's annotations.

``ruff check`` (pyproject's [tool.ruff]) on the three packages and ``mypy`` (pyproject's
[tool.mypy]) on what it names must pass; each runs in a subprocess and a failure shows its
output. They are the `lint` extra (``pip install -c .ci/constraints.txt -e '.[lint]'``): without
it these two tests are skipped, saying so. The annotation test needs no tool: every parameter
and the return of each public callable of ``cosim`` is annotated, and the annotations resolve."""

import importlib.util
import inspect
import subprocess
import sys
import typing
from pathlib import Path

import pytest

import cosim
import cosim.errors

ROOT = Path(__file__).resolve().parents[2]
LINTED = ("cosim", "build_scripts", "fmu_src")


def _tool(module, args, **kwargs):
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (the lint extra: pip install -c .ci/constraints.txt -e '.[lint]')")
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True, **kwargs)


def test_ruff_check_passes_on_the_packages():
    run = _tool("ruff", ["check", "--no-cache", *LINTED])
    assert run.returncode == 0, f"ruff check {' '.join(LINTED)} fails:\n{run.stdout}{run.stderr}"


def test_mypy_passes(tmp_path):
    run = _tool("mypy", ["--cache-dir", str(tmp_path / "mypy_cache")])
    assert run.returncode == 0, f"mypy fails:\n{run.stdout}{run.stderr}"


# --- the public API is annotated -------------------------------------------------------------


def _own_callables(cls):
    """The class's public methods, properties' getters and dunder protocol methods defined in
    the class itself (its own ``__init__`` included; a dataclass's generated one too)."""
    out = {}
    for name, value in vars(cls).items():
        if isinstance(value, property):
            out[name] = value.fget
        elif inspect.isfunction(value) and (
            not name.startswith("_") or name in ("__init__", "__enter__", "__exit__", "__getitem__", "__len__")
        ):
            out[name] = value
    return out


def public_callables():
    """``{qualified name: function}`` of the names issue 28 lists: simulate, Simulation, System,
    Component, Connection, Result, load_system, save_ssp, the error classes; and the rest of
    ``cosim``'s functions that take part in them (check, time_grid, write_csv)."""
    out = {}
    for name in ("simulate", "load_system", "save_ssp", "check", "time_grid", "write_csv"):
        out[f"cosim.{name}"] = getattr(cosim, name)
    for name in ("Simulation", "System", "Component", "Connection", "Result"):
        cls = getattr(cosim, name)
        for attr, fn in _own_callables(cls).items():
            out[f"cosim.{name}.{attr}"] = fn
    for name, cls in vars(cosim.errors).items():
        if inspect.isclass(cls) and cls.__module__ == "cosim.errors":
            for attr, fn in _own_callables(cls).items():
                out[f"cosim.errors.{name}.{attr}"] = fn
    return out


def missing_annotations(fn):
    """The names of ``fn``'s unannotated parameters (``self`` aside), and "return" when its
    return is not annotated."""
    sig = inspect.signature(fn)
    params = list(sig.parameters.values())
    if params and params[0].name in ("self", "cls"):
        params = params[1:]
    missing = [p.name for p in params if p.annotation is inspect.Parameter.empty]
    if sig.return_annotation is inspect.Signature.empty:
        missing.append("return")
    return missing


def test_the_walk_finds_the_public_api():
    """The listing below is not empty by accident: it holds each named piece."""
    names = public_callables()
    for expected in (
        "cosim.simulate",
        "cosim.Simulation.__init__",
        "cosim.Simulation.advance_to",
        "cosim.System.__init__",
        "cosim.System.close",
        "cosim.Component.__init__",
        "cosim.Connection.path",
        "cosim.Result.to_csv",
        "cosim.Result.success",
        "cosim.load_system",
        "cosim.save_ssp",
        "cosim.errors.CosimError.__init__",
        "cosim.errors.SystemDescriptionError.__init__",
    ):
        assert expected in names


def test_unannotated_is_found():
    def f(a, b: int):
        return a

    assert missing_annotations(f) == ["a", "return"]


def test_the_public_api_is_annotated():
    gaps = {name: m for name, fn in public_callables().items() if (m := missing_annotations(fn))}
    assert not gaps, "not annotated: " + "; ".join(f"{n} ({', '.join(m)})" for n, m in sorted(gaps.items()))


def test_the_public_annotations_resolve():
    """A string annotation with a typo would pass the test above: each one is evaluated."""
    bad = {}
    for name, fn in public_callables().items():
        try:
            typing.get_type_hints(fn)
        except Exception as exc:  # NameError, TypeError: the annotation does not resolve
            bad[name] = f"{type(exc).__name__}: {exc}"
    for name in ("System", "Component", "Connection", "Result"):
        try:
            typing.get_type_hints(getattr(cosim, name))
        except Exception as exc:
            bad[f"cosim.{name} fields"] = f"{type(exc).__name__}: {exc}"
    assert not bad, "annotations that do not resolve: " + "; ".join(f"{n}: {e}" for n, e in sorted(bad.items()))
