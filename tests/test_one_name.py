"""Issue 21, item 5: one module, one name. The checkout's folders cosim/cstr, build_scripts
and fmu_src/cstr_sfl are the packages cstr_cosim, cstr_cosim.fmu_build and cstr_sfl; their
files cannot be imported a second time under the folder's name (from the repository root,
where the folders are on sys.path), so no class exists twice."""
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("second,first", [("cosim.cstr", "cstr_cosim"), ("cosim.cstr.cases", "cstr_cosim"),
                                          ("build_scripts.build", "cstr_cosim.fmu_build"),
                                          ("fmu_src.cstr_sfl", "cstr_sfl")])
def test_a_second_name_cannot_be_imported(second, first):
    proc = subprocess.run([sys.executable, "-c", f"import {second}"], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)
    assert proc.returncode != 0 and "ImportError" in proc.stderr and f"import {first}" in proc.stderr, proc.stderr


def test_the_one_names_import_and_share_their_classes():
    code = ("import cstr_cosim.cases, cstr_cosim.fmu_build.build, cstr_sfl, cosim, sys; "
            "assert not [m for m in sys.modules if m.startswith(('cosim.cstr', 'build_scripts', 'fmu_src'))]; "
            "print('ok')")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.stdout.strip() == "ok", proc.stderr


def test_generated_code_shows_its_lines_in_tracebacks():
    """The generated loop and integrators are registered in linecache (tracebacks, pdb)."""
    import linecache
    import traceback
    from cstr_sfl.dop853 import integrate_dense
    calls = []

    def f(t, y):
        calls.append(t)
        if len(calls) > 3:            # past the initial step (2 calls) and the first stage: the second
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
