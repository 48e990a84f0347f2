"""A host whose Python ends before it frees our instances. The guard never calls
into a finalized or finalizing interpreter: every call of such an instance is answered by the
guard (fmi*Terminate: Warning, fmi*FreeInstance frees the guard's side, any other call: Error),
with the reason through the host's logger where that logger can still be called.

Three hosts, both FMI versions: OMSimulator's Python API (its models are destroyed by a static
destructor at exit, after Py_Finalize: a script that ends without terminate()/delete(), e.g.
because initialize() raised, reached pythonfmu after the interpreter was gone: SIGSEGV, exit
139, measured on both versions before this fix); our C hosts embedding Python and ending it
first (the same SIGSEGV); fmpy instances freed in a __del__ while Python finalizes (the model's
Python code then ran in the half torn-down interpreter and failed) (issue 27 (4))."""

import subprocess
import sys
from pathlib import Path

import pytest

from cosim.ssp import save_ssp
from cstr_cosim.fmu_build.closed_loop import closed_loop_system
from support.host_cases import libpython
from support.c_hosts import Unzipped, memory_errors as _memory_errors
from support.ssp_tools import host_env
from support.host_venvs import HostUnavailable, host_python

GONE = "this process's Python interpreter is finalized or being finalized"


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def version(request):
    return request.param


@pytest.fixture
def built(version, request):
    return request.getfixturevalue("fmus3" if version == 3 else "fmus")


# -- OMSimulator -------------------------------------------------------------------------------

# instantiates and initializes the SSP and ends: no terminate(), no delete()
OMS_LEAVE = """
import sys
from OMSimulator import SSP
from OMSimulator.capi import Capi, Status
if sys.argv[2:]:
    assert Capi.setCommandLineOption(sys.argv[2]) == Status.ok
model = SSP(sys.argv[1]).instantiate()
model.setStopTime(1.0)
model.initialize()
print("initialized", flush=True)
"""


def omsimulator(ssp, version, tmp_path):
    try:
        python = host_python("omsimulator")
    except HostUnavailable as exc:
        pytest.skip(f"omsimulator is not available here: {exc}")
    # the FMI 3.0 SSP needs the fixed-point loop solver (see test_hosts_ssp2.py)
    option = ["--algLoopSolver=fixedpoint"] if version == 3 else []
    return subprocess.run(
        [str(python), "-c", OMS_LEAVE, str(ssp), *option],
        cwd=tmp_path,
        env=host_env(),
        capture_output=True,
        text=True,
        timeout=600,
    )


def closed_loop_ssp(built, version, path, **reactor):
    system = closed_loop_system(Path(built["Reactor"]).parent, stop_time=1.0, step_size=0.1)
    for comp in system.components:
        if comp.name == "reactor":
            comp.parameters.update(reactor)
    return save_ssp(system, path, version="2.0" if version == 3 else "1.0")


def test_omsimulator_ends_by_its_own_exit_code_when_initialize_raises(built, version, tmp_path):
    """Da1 = -1 is refused at initialization: the script ends with the exception (exit 1), and
    OMSimulator frees our instances after Py_Finalize: said, no signal."""
    done = omsimulator(closed_loop_ssp(built, version, tmp_path / "bad.ssp", Da1=-1.0), version, tmp_path)
    log = done.stdout + done.stderr
    assert done.returncode == 1, log[-3000:]
    assert "Failed to initialize model" in log and "invalid Da1 = -1.0" in log, log[-3000:]
    assert f"fmi{version}FreeInstance: {GONE}" in log, log[-3000:]


def test_omsimulator_exits_0_when_a_script_leaves_its_model_to_the_exit(built, version, tmp_path):
    done = omsimulator(closed_loop_ssp(built, version, tmp_path / "good.ssp"), version, tmp_path)
    log = done.stdout + done.stderr
    assert done.returncode == 0 and "initialized" in done.stdout, log[-3000:]
    assert f"fmi{version}FreeInstance: {GONE}" in log, log[-3000:]


# -- a C host that embeds Python and ends it first ---------------------------------------------


def c_host_ending_python(version, built, host, tmp_path, valgrind):
    fmu = Unzipped(built["Reactor"], tmp_path / "Reactor")
    if version == 3:
        lib, resources = fmu.dir / "binaries" / "x86_64-linux" / "Reactor.so", str(fmu.dir / "resources") + "/"
    else:
        lib, resources = fmu.lib, fmu.resources
    argv = [str(host), str(lib), fmu.guid, resources, "3", "0.01", str(fmu.vr["u"]), "0.5", str(fmu.vr["w1"])]
    if valgrind:
        argv = ["valgrind", "-q"] + argv
    env = {"FMU_HOST_EMBED_PYTHON": str(libpython()[0]), "PYTHONMALLOC": "malloc"}
    return subprocess.run(
        ["env", "-i", *(f"{k}={v}" for k, v in env.items()), *argv], capture_output=True, text=True, timeout=900
    )


@pytest.mark.slow
@pytest.mark.parametrize("valgrind", [False, True], ids=["plain", "valgrind"])
def test_a_c_host_that_ends_python_before_terminate_and_free(
    built,
    version,
    fmu_host,
    c_host3,
    tmp_path,  # noqa: F811
    valgrind,
):
    if valgrind and subprocess.run(["which", "valgrind"], capture_output=True).returncode != 0:
        pytest.skip("valgrind is not installed")
    done = c_host_ending_python(version, built, c_host3 if version == 3 else fmu_host, tmp_path, valgrind)
    assert done.returncode == 0 and len(done.stdout.splitlines()) == 3, done.stderr[-3000:]
    assert "Py_FinalizeEx: 0" in done.stderr
    assert f"fmi{version}Terminate: 1" in done.stderr, done.stderr[-3000:]  # fmi*Warning
    if version == 2:  # FMI 3.0: the host turned logging off, only errors reach it
        assert f"fmi2Terminate: not forwarded to the model: {GONE}" in done.stderr, done.stderr[-3000:]
        assert f"fmi2FreeInstance: {GONE}" in done.stderr, done.stderr[-3000:]
    if valgrind:
        assert _memory_errors(done.stderr) == [], _memory_errors(done.stderr)[:2]


# -- fmpy, the instance freed while Python finalizes -------------------------------------------

FMPY_LEAVE = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
md = read_model_description(sys.argv[1])
three = md.fmiVersion.startswith("3")
out, finalizing = sys.stdout, sys.is_finalizing


class Held:
    def __init__(self):
        self.f = (FMU3Slave if three else FMU2Slave)(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                                                     modelIdentifier=md.coSimulation.modelIdentifier,
                                                     instanceName="held")
        self.f.instantiate()
        if not three:
            self.f.setupExperiment(startTime=0.0)
        self.f.enterInitializationMode()
        self.f.exitInitializationMode()

    def __del__(self):
        out.write(f"finalizing {finalizing()}\\n")
        terminate = getattr(self.f, "fmi3Terminate" if three else "fmi2Terminate")
        for name, call in (("doStep", lambda: self.f.doStep(0.0, 0.01)),
                           ("terminate", lambda: terminate(self.f.component)),
                           ("freeInstance", self.f.freeInstance)):
            try:
                out.write(f"{name} {call()}\\n")
            except Exception as exc:
                out.write(f"{name} {exc}\\n")
        out.flush()


held = Held()       # freed when Python clears this module, while it finalizes
print("initialized", flush=True)
"""


@pytest.mark.slow
def test_fmpy_instances_freed_while_python_finalizes_reach_no_model(built, version, tmp_path):
    """Without the fix the model's doStep ran in the half torn-down interpreter and failed there,
    and fmi*Terminate was forwarded."""
    done = subprocess.run(
        [sys.executable, "-c", FMPY_LEAVE, str(built["Reactor"])], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr[-3000:]
    lines = [line for line in done.stdout.splitlines() if not line.startswith("[")]  # not fmpy's log
    assert lines[:2] == ["initialized", "finalizing True"], done.stdout
    assert lines[2] == f"doStep fmi{version}DoStep failed with status 3 (error).", done.stdout
    assert lines[3] == "terminate 1", done.stdout  # fmi*Warning
    assert lines[4] == "freeInstance None", done.stdout
    if version == 2:  # fmpy's FMI 2.0 logger is a C function (it formats) and prints
        assert f"fmi2DoStep: not forwarded to the model: {GONE}" in done.stdout, done.stdout
