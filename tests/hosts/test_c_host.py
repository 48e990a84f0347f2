"""Our FMUs in hosts that know nothing of Python: a C program under `env -i` (no LD_PRELOAD,
no PYTHONHOME), a host whose threads change, the exit path under valgrind, and fmpy as a
Python host that must be left as it was. The linux64 library (the guard) loads a libpython
itself, gives it its home, keeps one Python thread state per host thread and finalizes
pythonfmu's state before pythonfmu's own exit-time destructors.

Other tools (libcosim, OMSimulator, ecos, FMU containers) are in tests/hosts/.
"""

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from support.c_hosts import Unzipped, libpython, memory_errors as _memory_errors

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def reactor(fmus, tmp_path):
    return Unzipped(fmus["Reactor"], tmp_path / "Reactor")


def run_host(host, fmu, steps=100, h=0.01, env=None, lib=None, valgrind=False, timeout=300):
    """The C host under `env -i` plus `env`: (returncode, rows as an array, stderr)."""
    argv = [
        str(host),
        str(lib or fmu.lib),
        fmu.guid,
        fmu.resources,
        str(steps),
        str(h),
        str(fmu.vr["u"]),
        "0.5",
        str(fmu.vr["w1"]),
        str(fmu.vr["w2"]),
    ]
    if valgrind:
        argv = ["valgrind", "-q", "--error-exitcode=0"] + argv
    cmd = ["env", "-i"] + [f"{k}={v}" for k, v in (env or {}).items()] + argv
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    rows = [[float(x) for x in line.split()] for line in proc.stdout.splitlines() if line.strip()]
    return proc.returncode, np.array(rows), proc.stderr


def fmpy_rows(fmu_path, steps, h):
    """The same experiment in fmpy (the input held at 0.5 from t = 0)."""
    from fmpy import simulate_fmu

    table = np.array([(0.0, 0.5)], dtype=[("time", float), ("u", float)])
    res = simulate_fmu(
        str(fmu_path), stop_time=steps * h, step_size=h, output_interval=h, input=table, output=["w1", "w2"]
    )
    return np.column_stack([res["w1"][1:], res["w2"][1:]])


@pytest.mark.slow
def test_a_c_host_needs_no_preparation(fmus, fmu_host, reactor):
    """env -i: no LD_PRELOAD, no PYTHONHOME, no PATH. The library finds the libpython the FMU
    was built with, and the rows equal fmpy's on the same FMU."""
    rc, rows, err = run_host(fmu_host, reactor)
    assert rc == 0, err
    assert rows.shape == (100, 2)
    assert np.max(np.abs(rows - fmpy_rows(fmus["Reactor"], 100, 0.01))) <= 1e-12
    assert "Error" not in err and "Warning" not in err, err


def test_the_named_libpython_is_taken_and_a_wrong_one_is_said(fmu_host, reactor):
    rc, rows, err = run_host(fmu_host, reactor, steps=3, env={"CSTR_FMU_LIBPYTHON": libpython()})
    assert rc == 0 and rows.shape == (3, 2) and err == "", err
    rc, rows, err = run_host(fmu_host, reactor, steps=3, env={"CSTR_FMU_LIBPYTHON": "/nowhere/libpython3.so"})
    assert rc == 0 and rows.shape == (3, 2), err
    assert "$CSTR_FMU_LIBPYTHON = /nowhere/libpython3.so could not be loaded; took " in err, err


def test_the_interpreter_gets_the_home_of_its_library(fmu_host, reactor, tmp_path):
    """The first python3 on PATH belongs to another 'installation' (a prefix with an empty
    os.py): an interpreter left to search from PATH takes it and dies (measured with the guard
    before this one: 'Fatal Python error'); the guard gives it its own library's home."""
    fake = tmp_path / "other-python"
    (fake / "bin").mkdir(parents=True)
    ver = f"{sys.version_info.major}.{sys.version_info.minor}"
    (fake / "lib" / f"python{ver}" / "lib-dynload").mkdir(parents=True)
    (fake / "lib" / f"python{ver}" / "os.py").write_text("")
    (fake / "bin" / "python3").write_text("#!/bin/sh\n")
    (fake / "bin" / "python3").chmod(0o755)
    rc, rows, err = run_host(fmu_host, reactor, steps=3, env={"PATH": fake / "bin", "LD_PRELOAD": libpython()})
    assert rc == 0 and rows.shape == (3, 2), err


def _unshare_works():
    return shutil.which("unshare") and subprocess.run(["unshare", "-m", "true"], capture_output=True).returncode == 0


@pytest.mark.skipif(not _unshare_works(), reason="needs `unshare -m` (root) to hide every libpython")
def test_without_any_libpython_instantiate_fails_saying_what_was_tried(fmu_host, reactor):
    """Every libpython the guard could find is hidden (bind-mounted /dev/null in a private
    mount namespace): fmi2Instantiate returns NULL and the host's logger is told what was
    tried and what to set."""
    rules = reactor.dir / "resources" / "fmi_guard.txt"
    rules.write_text(re.sub(r"(?m)^libpython .*$", "libpython /nowhere/libpython3.99.so.1.0", rules.read_text()))
    hide = []
    for name in [f"libpython3.{m}.so.1.0" for m in range(9, 14)]:
        for d in ("/lib", "/usr/lib", "/lib/x86_64-linux-gnu", "/usr/lib/x86_64-linux-gnu", "/usr/local/lib"):
            if os.path.isfile(f"{d}/{name}"):
                hide.append(f"mount --bind /dev/null {d}/{name}")
    script = " && ".join(hide + ['exec "$0" "$@"'])
    argv = [
        "unshare",
        "-m",
        "sh",
        "-c",
        script,
        "env",
        "-i",
        str(fmu_host),
        str(reactor.lib),
        reactor.guid,
        reactor.resources,
        "1",
        "0.01",
        "-1",
        "0",
        str(reactor.vr["w1"]),
    ]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 4 and proc.stdout == "", proc.stderr
    assert (
        "fmi2Instantiate: this process has no libpython and none could be loaded; tried: "
        "$CSTR_FMU_LIBPYTHON (not set); /nowhere/libpython3.99.so.1.0 (" in proc.stderr
    ), proc.stderr
    assert "libpython3.13.so.1.0" in proc.stderr and "libpython3.9.so.1.0" in proc.stderr
    assert "Set CSTR_FMU_LIBPYTHON to the path of a shared libpython" in proc.stderr
    assert "fmi2Instantiate failed" in proc.stderr


def _tstate_id(err):
    m = re.search(r"python thread state id (\d+)", err)
    assert m, err
    return int(m.group(1))


def test_one_python_thread_state_per_host_thread(fmu_host, reactor):
    """A host thread without a Python thread state: pythonfmu alone makes and frees one in
    every FMI call (measured: id 2007 after 1000 steps); the guard keeps one per thread.
    Python numbers every thread state it makes, so the id after the run counts them."""
    rc, rows, err = run_host(fmu_host, reactor, steps=1000, h=0.001, env={"FMU_HOST_TSTATE_ID": 1})
    assert rc == 0 and rows.shape == (1000, 2), err
    assert _tstate_id(err) <= 5, err


def test_a_host_that_changes_threads_gets_the_same_rows(fmu_host, reactor):
    """Steps made by 4 threads one after another (each ends after its share): the same rows,
    and each ending thread's Python state is given back without disturbing the interpreter."""
    rc, rows, err = run_host(fmu_host, reactor, steps=200, h=0.005)
    assert rc == 0, err
    rc, rows4, err = run_host(fmu_host, reactor, steps=200, h=0.005, env={"FMU_HOST_THREADS": 4})
    assert rc == 0, err
    assert rows4.shape == (200, 2) and np.array_equal(rows, rows4)
    assert err == "", err


needs_valgrind = pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")


@pytest.mark.slow
@needs_valgrind
def test_the_exit_path_is_clean_in_a_host_that_never_finalizes(fmu_host, reactor):
    """The host never calls finalizePythonInterpreter(): clean at exit. The check can fail:
    pythonfmu's own binary, loaded the same way, reads freed memory at exit."""
    env = {"PYTHONMALLOC": "malloc", "FMU_HOST_NO_FINALIZE": 1, "LD_PRELOAD": libpython()}
    rc, rows, err = run_host(fmu_host, reactor, steps=3, env=env, valgrind=True, timeout=600)
    assert rc == 0 and rows.shape == (3, 2), err[-2000:]
    assert _memory_errors(err) == [], _memory_errors(err)[:1]
    bare = reactor.lib.with_name(reactor.lib.stem + ".pythonfmu.so")
    rc, rows, err = run_host(fmu_host, reactor, steps=3, env=env, lib=bare, valgrind=True, timeout=600)
    assert rows.shape == (3, 2), err[-2000:]
    assert any("finalizePythonInterpreter" in b for b in _memory_errors(err)), err[-3000:]


FMPY_RUN = """
import sys
import fmpy
before_path, before_modules = list(sys.path), set(sys.modules)
for name in sys.argv[1:]:
    res = fmpy.simulate_fmu(name, stop_time=0.05, step_size=0.01)
    print(name, len(res))
print("path", [p for p in sys.path if p not in before_path])
print("modules", sorted(m for m in set(sys.modules) - before_modules
                        if "resources" in (getattr(sys.modules[m], "__file__", None) or "")))
"""


@pytest.mark.slow
@needs_valgrind
def test_fmpy_exits_clean_under_valgrind(fmus, tmp_path):
    """fmpy frees the instance and unloads the library, and never calls
    finalizePythonInterpreter(): no invalid access at exit (the guard finalizes pythonfmu's
    state when it is unloaded). The check can fail: pythonfmu's bare binary in the same FMU
    reads freed memory at exit."""
    script = tmp_path / "run.py"
    script.write_text(FMPY_RUN)
    bare = tmp_path / "Bare.fmu"
    with zipfile.ZipFile(fmus["Reactor"]) as src, zipfile.ZipFile(bare, "w") as dst:
        for item in src.infolist():
            if item.filename == "binaries/linux64/Reactor.so":
                continue
            data = src.read(item)
            name = item.filename
            if name == "binaries/linux64/Reactor.pythonfmu.so":
                name = "binaries/linux64/Reactor.so"
            dst.writestr(name, data)
    found = {}
    for key, fmu in (("ours", fmus["Reactor"]), ("bare", bare)):
        proc = subprocess.run(
            ["valgrind", "-q", sys.executable, str(script), str(fmu)],
            env=dict(os.environ, PYTHONMALLOC="malloc"),
            capture_output=True,
            text=True,
            timeout=900,
        )
        assert proc.returncode == 0 and f"{fmu} 51" in proc.stdout, proc.stderr[-3000:]
        found[key] = _memory_errors(proc.stderr)
    assert found["ours"] == [], found["ours"][:1]
    assert found["bare"] != [], "the bare pythonfmu binary was expected to read freed memory at exit"


def test_fmpy_is_left_as_it_was(fmus, tmp_path):
    """After simulate_fmu of each of our FMUs (twice), nothing of them stays in sys.path (their
    deleted temporary resources folders) or sys.modules (pythonfmu, the slaves, cstr_sfl)."""
    script = tmp_path / "run.py"
    script.write_text(FMPY_RUN)
    names = [str(fmus[n]) for n in ("Reactor", "Controller", "Reference", "Sensor")] * 2
    proc = subprocess.run([sys.executable, str(script), *names], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "path []" in lines, proc.stdout
    assert "modules []" in lines, proc.stdout
