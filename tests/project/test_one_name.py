"""One module, one name (issue 21, item 5; issue 28, item 5: one folder, one import name). Each
package is the folder of its name under one of the design's top-level folders (cosim/ is cosim,
fmu_src/cstr_sfl is cstr_sfl, build_scripts/cstr_cosim is cstr_cosim), as pyproject.toml maps
them; no fence is needed, and every module, the FMUs' model scripts included, imports under its
one name from the installed package."""

import ast
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NAMES = {"cosim": "cosim", "cstr_sfl": "fmu_src/cstr_sfl", "cstr_cosim": "build_scripts/cstr_cosim"}


def test_every_package_is_the_folder_of_its_name():
    """The mapping in pyproject.toml is the tree: each import name's folder ends in the name's
    path (a newcomer reads the import name off the path), and every folder with an __init__.py
    below it is one of the packages the wheel installs."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert config["package-dir"] == NAMES
    for name, folder in NAMES.items():
        assert Path(folder).name == name and (ROOT / folder / "__init__.py").is_file()
    packages = set()
    for name, folder in NAMES.items():
        for init in (ROOT / folder).rglob("__init__.py"):
            rel = init.parent.relative_to(ROOT / folder)
            packages.add(".".join((name,) + rel.parts))
    assert packages == set(config["packages"]), packages


def test_no_fence_and_no_second_name():
    """No package refuses a name by raising ImportError (the fences issue 21 added)."""
    for name, folder in NAMES.items():
        for path in (ROOT / folder).rglob("*.py"):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Raise) and node.exc is not None:
                    call = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                    assert getattr(call, "id", None) != "ImportError", f"{path}:{node.lineno}"


@pytest.mark.slow
def test_every_module_imports_under_its_one_name_and_shares_its_classes():
    """Every module of the three packages, the FMUs' model scripts (reactor_model, ...) among
    them, imports under its one name (in a new process, from the repository root, as the tests
    and users there do); no module is loaded under a second name."""
    modules = []
    for name, folder in NAMES.items():
        for path in sorted((ROOT / folder).rglob("*.py")):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = (name,) + rel.parts
            if parts[-1] in ("__init__", "__main__"):
                parts = parts[:-1]
            modules.append(".".join(parts))
    code = (
        "import importlib, sys\n"
        f"for m in {sorted(set(modules))!r}:\n"
        "    importlib.import_module(m)\n"
        "paths = {}\n"
        "for name, mod in list(sys.modules.items()):\n"
        "    f = getattr(mod, '__file__', None)\n"
        f"    if f and f.startswith({tuple(str(ROOT / folder) + '/' for folder in NAMES.values())!r}):\n"
        "        paths.setdefault(f, []).append(name)\n"
        "twice = {f: n for f, n in paths.items() if len(n) > 1}\n"
        "assert not twice, twice\n"
        "assert not [m for m in sys.modules if m.split('.')[0] in ('build_scripts', 'fmu_src')]\n"
        "print(len(" + repr(sorted(set(modules))) + "))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert proc.returncode == 0 and proc.stdout.strip() == str(len(set(modules))), proc.stderr[-3000:]
    assert "cstr_cosim.fmu_build.reactor_model" in modules


def test_a_bundled_model_script_imports_its_own_copy_of_the_model():
    """In an FMU, the model scripts import the copy of cstr_sfl bundled beside them (relative:
    two builds in one process never share a module); in the package, the installed one."""
    from cstr_cosim.fmu_build.build import FMUS, spec_sources

    sources = dict(spec_sources(FMUS["Reactor"]))
    script = sources[f"{FMUS['Reactor'].lib}/reactor_model.py"].decode()
    assert "from .cstr_sfl.parameters import PlantParameters" in script
    assert "from cstr_sfl" not in script
    here = (ROOT / "build_scripts/cstr_cosim/fmu_build/reactor_model.py").read_text()
    assert "from cstr_sfl.parameters import PlantParameters" in here


def test_generated_code_shows_its_lines_in_tracebacks():
    """The generated loop and integrators are registered in linecache (tracebacks, pdb)."""
    import linecache
    import traceback
    from cstr_sfl.dop853 import integrate_dense

    calls = []

    def f(t, y):
        calls.append(t)
        if len(calls) > 3:  # past the initial step (2 calls) and the first stage: the second
            raise ZeroDivisionError
        return (1.0,)

    try:
        integrate_dense(f, 0.0, (1.0,), [1.0], 1e-10, 1e-12)
    except ZeroDivisionError as exc:
        frames = traceback.extract_tb(exc.__traceback__)
    generated = [f for f in frames if f.filename.startswith("<cstr_sfl.dop853 integrate_dense")]
    assert generated and generated[0].line.startswith("K1_0, = f(t + "), frames
    assert linecache.getline(generated[0].filename, generated[0].lineno).strip() == generated[0].line


def test_no_import_circle_in_the_model_package():
    """plant.py (the equations, the model forms) imports nothing of parameters.py."""
    text = (ROOT / "fmu_src" / "cstr_sfl" / "plant.py").read_text()
    assert "parameters" not in "".join(line for line in text.splitlines() if "import" in line)
