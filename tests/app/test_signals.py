"""SIGTERM and SIGHUP end both command lines as Ctrl-C does - the rows so far
kept (``.incomplete.csv``), no temporary folder left in TMPDIR nor staging folder in the
artifacts, exit status 128 + the signal (130, 143, 129) - and a signal that waits for an FMU's
call that takes minutes (blocked in C, where no Python signal handler runs) is said once; a
second one ends the command at once with the rows so far written. Every signal is sent after
a marker (a line of output, a file) says where the run is, never after a guessed sleep; the
time limits are bounds against a hang, not measurements (issue 27, item 5)."""

import os
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

from support.cli_output import without_progress

ROOT = Path(__file__).resolve().parents[2]
FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
HANG = 300.0  # seconds: a bound against a hang, never reached when it works
SIGNALS = [signal.SIGINT, signal.SIGTERM, signal.SIGHUP]
STATUS = {signal.SIGINT: 130, signal.SIGTERM: 143, signal.SIGHUP: 129}
NOTICE = "waiting for an FMU's call to return"


def wait_for(condition, what):
    end = time.monotonic() + HANG
    while not condition():
        assert time.monotonic() < end, f"never: {what}"
        time.sleep(0.005)


def read_line(stream, starting, seen):
    """Lines of ``stream`` up to the first that starts with ``starting`` (kept in ``seen``)."""
    for line in stream:
        seen.append(line.rstrip("\n"))
        if line.startswith(starting):
            return line
    pytest.fail(f"no line {starting!r} in {seen}")


@pytest.fixture(scope="module")
def fmus(tmp_path_factory):
    """The Gate FMU (Python: its doStep waits for a file in Python code) and the Block FMU
    (plain C: its doStep waits for a file in C), and an SSP of both."""
    from cosim import Component, System
    from cosim.ssp import save_ssp
    from cstr_cosim.fmu_build.build import FmuSpec, build_spec

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    root = tmp_path_factory.mktemp("signal_fmus")
    gate = build_spec(
        FmuSpec(
            "Gate",
            "cosim_fixture_gate_slave.py",
            "cosim_fixture_gate_lib",
            source_dir=FIXTURES,
            equations="<p>test fixture Gate</p>",
        ),
        root,
    )
    so = root / "Block.so"
    subprocess.run(
        [cc, "-shared", "-fPIC", "-O2", "-fvisibility=hidden", "-o", str(so), str(FIXTURES / "c_block" / "block.c")],
        check=True,
    )
    block = root / "Block.fmu"
    with zipfile.ZipFile(block, "w") as z:
        z.write(FIXTURES / "c_block" / "modelDescription.xml", "modelDescription.xml")
        z.write(so, "binaries/linux64/Block.so")
    ssp = save_ssp(
        System([Component("g", gate), Component("b", block)], stop_time=1.0, step_size=0.001), root / "GateBlock.ssp"
    )
    return {"gate": gate, "block": block, "ssp": ssp}


def simulate(ssp, out, tmp, **env):
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cosim",
            "simulate",
            str(ssp),
            "--output-file",
            str(out),
            "--record",
            "g.y",
            "b.y",
            "--verbose",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=out.parent,
        env=dict(os.environ, TMPDIR=str(tmp), PYTHONUNBUFFERED="1", **env),
    )


def finish(proc):
    try:
        return proc.communicate(timeout=HANG)
    finally:
        if proc.poll() is None:
            proc.kill()


def fresh_tmp(tmp_path):
    tmp = tmp_path / "TMPDIR"
    tmp.mkdir()
    return tmp


def check_rows(path, t_max):
    """The rows of an incomplete CSV: from t = 0 in steps of 1 ms, none after ``t_max``."""
    rows = read_csv(path)
    t = rows["time"]
    assert len(rows) >= 1 and t[0] == 0.0 and t[-1] <= t_max + 1e-12, t[-3:]
    np.testing.assert_allclose(t, np.arange(len(rows)) * 1e-3, rtol=0, atol=1e-12)
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_cosim_simulate_on_a_signal_keeps_the_rows_and_removes_the_temporary_folders(fmus, tmp_path, sig):
    """The signal reaches the run while the Gate FMU waits inside its doStep at t = 0.5 (in
    Python): the loop stops at the next communication point. Before the fix SIGTERM and SIGHUP
    ended the process by the signal: no rows, the SSP's and both FMUs' folders left in TMPDIR."""
    tmp = fresh_tmp(tmp_path)
    gate, out = tmp_path / "gate", tmp_path / "r.csv"
    proc = simulate(fmus["ssp"], out, tmp, COSIM_FIXTURE_GATE=str(gate))
    try:
        wait_for(Path(str(gate) + ".waiting").exists, "the Gate FMU waits at t = 0.5")
        proc.send_signal(sig)
        gate.touch()
    finally:
        stdout, stderr = finish(proc)
    assert proc.returncode == STATUS[sig], stderr
    assert stdout == "" and not out.exists()
    rows = check_rows(tmp_path / "r.incomplete.csv", 0.501)
    t_last = float(rows["time"][-1])
    by = "" if sig == signal.SIGINT else f" by {sig.name}"
    assert stderr.splitlines()[-1] == (
        f"cosim: interrupted{by} at t = {t_last!r}; the rows up to t = {t_last!r} in {tmp_path / 'r.incomplete.csv'}"
    ), stderr
    assert list(tmp.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=lambda s: s.name)
@pytest.mark.parametrize("fmu", ["block", "gate"])
def test_a_signal_waiting_for_an_fmus_call_is_said_once_and_a_second_ends_at_once(fmus, tmp_path, sig, fmu):
    """The run is inside a doStep that does not return (Block: in C, where no Python signal
    handler can run; Gate: in Python): the first signal makes the command say once that it
    waits for the FMU's call, the second ends it at once with the rows so far written and
    TMPDIR empty. Before the fix the second Ctrl-C was only noted: the command waited for the
    call (minutes) and SIGTERM killed it without its rows."""
    tmp = fresh_tmp(tmp_path)
    gate, out = tmp_path / "gate", tmp_path / "r.csv"
    env = {"COSIM_FIXTURE_BLOCK" if fmu == "block" else "COSIM_FIXTURE_GATE": str(gate)}
    proc = simulate(fmus["ssp"], out, tmp, **env)
    seen = []
    try:
        wait_for(Path(str(gate) + ".waiting").exists, f"the {fmu} FMU waits inside its doStep")
        proc.send_signal(sig)
        read_line(proc.stderr, f"cosim: {NOTICE}", seen)
        proc.send_signal(sig)
    finally:
        stdout, stderr = finish(proc)
    assert proc.returncode == STATUS[sig], (seen, stderr)
    lines = without_progress("\n".join(seen + stderr.splitlines()))
    assert [line for line in lines if NOTICE in line] == [lines[0]], lines  # said once
    by = "" if sig == signal.SIGINT else f" by {sig.name}"
    assert lines[-1] == (
        f"cosim: interrupted{by}; stopped at once; the rows so far in {tmp_path / 'r.incomplete.csv'}"
    ), lines
    rows = check_rows(tmp_path / "r.incomplete.csv", 0.5)
    assert float(rows["time"][-1]) == 0.5  # every step before the blocked one
    assert not out.exists() and list(tmp.iterdir()) == []
    gate.touch()  # (the process is gone: nothing waits)


# --- cstr-cosim run --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Artifacts with the FMUs built and case1's set in place (a run before)."""
    art = tmp_path_factory.mktemp("signals_run") / "artifacts"
    for command in (["build"], ["run", "case1"]):
        subprocess.run(
            [sys.executable, "-m", "cstr_cosim", "--artifacts", str(art)] + command,
            check=True,
            capture_output=True,
            timeout=HANG,
            cwd=ROOT,
        )
    return art


def staging(artifacts):
    return [p.name for p in artifacts.rglob("*") if "staging" in p.name or ".tmp" in p.name]


@pytest.mark.slow
@pytest.mark.parametrize("sig", SIGNALS, ids=lambda s: s.name)
def test_cstr_cosim_run_on_a_signal_keeps_the_rows_and_leaves_no_staging(built, tmp_path, sig):
    """The signal while case2 runs (its first progress line), case1's set in place from a run
    before: exit 128 + the signal, case1's set as it was, case2's rows in
    results/case2.incomplete.csv, no staging folder in the artifacts and nothing in TMPDIR.
    Before the fix SIGTERM and SIGHUP ended the process by the signal and left the hidden
    staging folders until a later run of the same case."""
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    before = {p: p.read_bytes() for p in sorted((artifacts / "results").glob("case1*"))}
    tmp = fresh_tmp(tmp_path)
    proc = subprocess.Popen(
        [sys.executable, "-m", "cstr_cosim", "--artifacts", str(artifacts), "-v", "run", "case2"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        cwd=tmp_path,
        env=dict(os.environ, TMPDIR=str(tmp), PYTHONUNBUFFERED="1"),
    )
    seen = []
    try:
        read_line(proc.stdout, "case2: t = 1/10 (10 %)", seen)
        proc.send_signal(sig)
    finally:
        out, _ = finish(proc)
    assert proc.returncode == STATUS[sig], (seen, out)
    errors = [line for line in without_progress(out) if line.startswith("cstr-cosim:")]
    by = "" if sig == signal.SIGINT else f" by {sig.name}"
    assert errors == [f"cstr-cosim: interrupted{by}; files of the cases already done are complete"], out
    results = artifacts / "results"
    assert len(read_csv(results / "case1.csv")) == 10001 and (results / "case1.json").is_file()
    assert {p: p.read_bytes() for p in sorted(results.glob("case1*"))} == before  # intact
    assert not (results / "case2.csv").exists() and not (results / "case2.json").exists()
    rows = read_csv(results / "case2.incomplete.csv")
    assert 1001 <= len(rows) <= 10001 and rows["time"][0] == 0.0
    assert staging(artifacts) == [] and list(tmp.iterdir()) == []


# --- a signal at the earliest moments of `cstr-cosim run`, at exact points ----------------------

SIGNAL_AT = Path(__file__).resolve().parents[1] / "fixtures" / "signal_at"  # its sitecustomize.py
POINTS = [
    "import:cosim",
    "import:cosim.console",
    "import:cstr_cosim.cli",
    "import:argparse",
    "import:numpy",
    "import:cstr_cosim.runner",
    "import:cstr_cosim.helper_pool",
    "import:multiprocessing.popen_fork",
    "import:cosim.master",
    "import:cosim.fmi",
    "exit",
]


def cstr_cosim_script():
    script = Path(sys.executable).with_name("cstr-cosim")
    if not script.is_file():
        pytest.skip("no cstr-cosim script beside this Python (not installed)")
    return script


@pytest.mark.slow
@pytest.mark.parametrize("at", POINTS)
def test_cstr_cosim_run_interrupted_at_the_earliest_points_exits_130(built, tmp_path, at):
    """Ctrl-C at exact points of the ``cstr-cosim`` script (tests/fixtures/signal_at: the
    process sends itself SIGINT the moment it first imports a module, or in its last atexit
    handler), from the first import the entry point makes to the interpreter's exit: always
    one line and exit 130, never the end by the signal (exit -2) with a traceback - what a
    Ctrl-C during the imports of the script pip writes did before the entry point
    cstr_cosim.command noted signals from its first line (the "1 in 10 at ~0.8 s" seen on a
    loaded machine: the imports take longer there)."""
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    tmp = fresh_tmp(tmp_path)
    env = dict(
        os.environ,
        TMPDIR=str(tmp),
        COSIM_TEST_SIGNAL_AT=at,
        PYTHONPATH=os.pathsep.join([str(SIGNAL_AT)] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
    )
    proc = subprocess.run(
        [str(cstr_cosim_script()), "--artifacts", str(artifacts), "run", "case1"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=HANG,
    )
    assert proc.returncode == 130, (proc.returncode, proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    errors = [line for line in without_progress(proc.stderr) if line.startswith("cstr-cosim:")]
    assert len(errors) == 1 and errors[0].startswith("cstr-cosim: interrupted"), proc.stderr
    assert staging(artifacts) == [] and list(tmp.iterdir()) == []


# --- issue 27, item 7: names are never patterns; a failure leaves no staging folder -------------

SHORT_CASE = """description = "short"
[experiment]
stop_time = 0.5
step_size = 0.01
[controller]
k1 = -2.0
k2 = -3.0
"""


def run_files(artifacts, tmp_path, *names):
    folder = tmp_path / "cases"
    folder.mkdir(exist_ok=True)
    for name in names:
        (folder / f"{name}.toml").write_text(SHORT_CASE)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "cstr_cosim",
            "--artifacts",
            str(artifacts),
            "run",
            *[str(folder / f"{n}.toml") for n in names],
        ],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=HANG,
    )


def outputs_of(artifacts, name):
    """The names of a case's files, compared as text (never a pattern)."""
    return sorted(
        p.name
        for d in ("results", "figures")
        if (artifacts / d).is_dir()
        for p in (artifacts / d).iterdir()
        if p.name.startswith(name + ".") or p.name.startswith(name + "_")
    )


@pytest.mark.slow
@pytest.mark.parametrize("name", ["**", "x[1]", "a?b"])
def test_a_case_file_named_like_a_pattern_runs_and_its_outputs_land(built, tmp_path, name):
    """Before the fix a case file ``**.toml`` ran whole, then failed with "Invalid pattern:
    '**'" and left its outputs in a hidden staging folder."""
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    proc = run_files(artifacts, tmp_path, name)
    assert proc.returncode == 0, proc.stderr
    assert "pattern" not in proc.stderr.lower()
    assert outputs_of(artifacts, name) == sorted(
        [f"{name}.csv", f"{name}.json", f"{name}_input.png", f"{name}_states.png"]
    )
    assert len(read_csv(artifacts / "results" / f"{name}.csv")) == 51
    assert staging(artifacts) == []


@pytest.mark.slow
def test_a_csv_that_cannot_be_written_is_one_line_and_the_case_before_stays_whole(built, tmp_path):
    """A folder where late's CSV goes: one line naming it, exit 1, no staging folder, late's
    rows kept as late.incomplete.csv; done (run before it in the same command) has its whole
    set; case1's set from before is as it was. Before the fix late's rows were lost."""
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    before = {p: p.read_bytes() for p in sorted((artifacts / "results").glob("case1*"))}
    (artifacts / "results" / "late.csv").mkdir()
    proc = run_files(artifacts, tmp_path, "done", "late")
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in without_progress(proc.stderr) if line.startswith("cstr-cosim:")]
    assert errors == [
        f"cstr-cosim: failed: cannot write {artifacts / 'results' / 'late.csv'}: is a folder, not a file"
    ], proc.stderr
    assert outputs_of(artifacts, "done") == ["done.csv", "done.json", "done_input.png", "done_states.png"]
    assert outputs_of(artifacts, "late") == ["late.csv", "late.incomplete.csv"]  # its rows kept
    assert (artifacts / "results" / "late.csv").is_dir()
    assert len(read_csv(artifacts / "results" / "late.incomplete.csv")) == 51
    assert {p: p.read_bytes() for p in sorted((artifacts / "results").glob("case1*"))} == before
    assert staging(artifacts) == []


@pytest.mark.slow
def test_a_file_where_results_goes_is_one_line_and_leaves_no_staging(built, tmp_path):
    """A file named results: one line naming it, exit 1, nothing made, no staging folder, the
    figures from before as they were. Before the fix the run said nothing, exited 0 and its
    whole set was gone (the failure to move it, met in the helper's callback, was lost)."""
    artifacts = tmp_path / "artifacts"
    shutil.copytree(built, artifacts)
    shutil.rmtree(artifacts / "results")
    (artifacts / "results").write_text("not a folder")
    before = {p: p.read_bytes() for p in sorted((artifacts / "figures").iterdir())}
    proc = run_files(artifacts, tmp_path, "done")
    assert proc.returncode == 1, proc.stderr
    errors = [line for line in without_progress(proc.stderr) if line.startswith("cstr-cosim:")]
    assert errors == [f"cstr-cosim: failed: cannot write {artifacts / 'results'}: is a file, not a folder"], proc.stderr
    assert {p: p.read_bytes() for p in sorted((artifacts / "figures").iterdir())} == before
    assert (artifacts / "results").read_text() == "not a folder"
    assert staging(artifacts) == []


SWALLOWED = r"""
import gc, os, signal, sys, weakref
from cosim import console
console.defer_interrupts("x: interrupted", command=True)()     # installs the command's handler

class Bomb:                       # a signal handled inside a finalizer ({where})
    def __del__(self):
        os.kill(os.getpid(), signal.{sig})
        for _ in range(1000):
            pass

class Target:
    pass

def callback(ref):
    os.kill(os.getpid(), signal.{sig})
    for _ in range(1000):
        pass

try:
    if "{where}" == "__del__":
        Bomb()
    else:
        t = Target()
        r = weakref.ref(t, callback)
        del t
    for _ in range(10 ** 7):
        pass
    print("not interrupted")
except KeyboardInterrupt:
    print("interrupted")
"""


@pytest.mark.parametrize("where", ["__del__", "weakref callback"])
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_signal_handled_inside_a_finalizer_is_not_lost(where, sig):
    """A command's first signal raises KeyboardInterrupt wherever the main thread is; inside a
    ``__del__`` or a weakref callback (importlib's module locks have one: the CI run of
    2026-12-23 caught a Ctrl-C there) the interpreter only prints it ("Exception ignored in")
    and carries on. It is raised again right after, with nothing printed."""
    v = subprocess.run(
        [sys.executable, "-c", SWALLOWED.format(where=where, sig=sig)],
        capture_output=True,
        text=True,
        timeout=HANG,
        cwd=ROOT,
    )
    assert v.stdout.strip() == "interrupted", (v.stdout, v.stderr)
    assert v.stderr == "", v.stderr


# a command line on cosim.console whose Ctrl-C lands inside an exec() of a string (as in the
# dataclasses and namedtuples made while a module is imported), run as `python -m`
EXEC_CLI = """
import signal
from cosim.console import command_main

def prepare(argv):
    return argv

def run(args):
    exec("import signal\\nsignal.raise_signal(signal.SIGINT)\\nfor _ in range(10 ** 7): pass")
    return 0

def main(argv=None):
    return command_main(argv, "execcli", prepare, run)
"""
EXEC_MAIN = """
import _signal
pressed = []
handler = lambda signum, frame: pressed.append(signum)
_signal.signal(_signal.SIGINT, handler)
from cosim.console import start
start("execcli", handler, pressed)
"""


def test_a_ctrl_c_that_crossed_an_exec_of_a_string_still_exits_130(tmp_path):
    """An exec() of a string records a KeyboardInterrupt that leaves it as unhandled in the
    interpreter, and Py_RunMain then killed the `python -m` process by SIGINT after the command
    had said "interrupted" and exited 130 (the CI failure of 2026-12-24: exit -2)."""
    (tmp_path / "execcli.py").write_text(EXEC_CLI)
    (tmp_path / "execmain.py").write_text(EXEC_MAIN)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    v = subprocess.run(
        [sys.executable, "-m", "execmain"], capture_output=True, text=True, timeout=HANG, cwd=tmp_path, env=env
    )
    assert (v.returncode, v.stderr.strip()) == (130, "execcli: interrupted"), (v.returncode, v.stderr)
