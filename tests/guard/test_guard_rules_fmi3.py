"""The project's FMI 3.0 FMUs (the guard, build_scripts/cstr_cosim/fmu_build/guard/fmi3_guard.c, in front
of pythonfmu3) through the same strictness tests as the FMI 2.0 set (tests/guard/test_guard_rules.py):
every co-simulation function in every state, variability, causality, types and ranges,
configuration errors from fmi3ExitInitializationMode, no NaN with OK, the master's error, the
host's tolerance, and a C host without libpython under env -i and valgrind; the FMU-state tests
(foreign, made up, crafted, fuzzed) are tests/guard/test_guard_rules.py's, run on both sets.

Oracles: the FMI 3.0.2 co-simulation state machine (4.2.1 with the common states of 2.3, the
table in fmi3_guard.c), the FMI 2.0 set's answers to the same questions, valgrind (issue 22)."""
import math
import shutil
import subprocess
import zipfile
from ctypes import byref, c_double, c_int32, c_size_t, c_uint
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import Component, Connection, System
from support.guard3_harness import DISCARD, ERROR, OK, Fmu
from support.guard_api import PROBES

ROOT = Path(__file__).resolve().parents[2]
STATES = ("instantiated", "initialization mode", "step mode", "terminated", "error")
# the guard's names of those states (its messages)
NAMED = {"instantiated": "Instantiated", "initialization mode": "Initialization Mode", "step mode": "Step Mode",
         "terminated": "Terminated", "error": "Terminated (after fmi3Error)"}


@pytest.fixture(scope="module")
def raw(fmus3):
    opened = {name: Fmu(fmus3[name]) for name in PROBES}
    yield opened
    for f in opened.values():
        f.close()


def drive(fmu, state, bad):
    i = fmu.instance()
    if state == "instantiated":
        return i
    assert i.enter_init() == OK, fmu.log[-3:]
    if state == "initialization mode":
        return i
    if state == "error":
        assert i.set(**bad) == OK, fmu.log[-3:]
        assert i.exit_init() == ERROR
        return i
    assert i.exit_init() == OK, fmu.log[-3:]
    if state == "terminated":
        assert i.f.fmi3Terminate(i.c) == OK
    return i


def _do_step(i):
    return i.do_step(0.0, 0.01)[0]


def _serialized_size(i):
    status, s = i.get_state()
    if status != OK:
        return status
    n = c_size_t()
    return i.f.fmi3SerializedFMUStateSize(i.c, s, byref(n))


ALL = set(STATES)
GETS = {"instantiated", "initialization mode", "step mode", "terminated", "error"}
SETS = {"instantiated", "initialization mode", "step mode"}


def probes(out, inp):
    """(function name, call, states where the standard allows it, how a refusal is worded)."""
    n0 = (c_uint * 0)()
    return [
        ("fmi3SetDebugLogging", lambda i: i.f.fmi3SetDebugLogging(i.c, True, 0, None), ALL, "state"),
        ("fmi3EnterInitializationMode", lambda i: i.enter_init(), {"instantiated"}, "state"),
        ("fmi3ExitInitializationMode", lambda i: i.exit_init(), {"initialization mode"}, "state"),
        ("fmi3DoStep", _do_step, {"step mode"}, "state"),
        ("fmi3Terminate", lambda i: i.f.fmi3Terminate(i.c), {"step mode"}, "state"),
        ("fmi3GetFloat64", lambda i: i.get_float64(out)[0], GETS, "state"),
        ("fmi3SetFloat64", lambda i: i.set_float64(**{inp: 0.25}), SETS, "state"),
        ("fmi3GetInt32", lambda i: i.f.fmi3GetInt32(i.c, n0, 0, None, 0), GETS, "state"),
        ("fmi3SetInt32", lambda i: i.f.fmi3SetInt32(i.c, n0, 0, None, 0), SETS, "state"),
        ("fmi3GetFMUState", lambda i: i.get_state()[0], ALL, "state"),
        ("fmi3SerializedFMUStateSize", _serialized_size, ALL, "state"),
        ("fmi3Reset", lambda i: i.f.fmi3Reset(i.c), ALL, "state"),
        # what these FMUs never do: no Event Mode, no structural parameters, no Model Exchange
        ("fmi3EnterEventMode", lambda i: i.f.fmi3EnterEventMode(i.c), set(), "state"),
        ("fmi3EnterStepMode", lambda i: i.f.fmi3EnterStepMode(i.c), set(), "state"),
        ("fmi3EnterConfigurationMode", lambda i: i.f.fmi3EnterConfigurationMode(i.c), set(), "state"),
        ("fmi3ExitConfigurationMode", lambda i: i.f.fmi3ExitConfigurationMode(i.c), set(), "state"),
        ("fmi3EvaluateDiscreteStates", lambda i: i.f.fmi3EvaluateDiscreteStates(i.c), set(), "state"),
        ("fmi3EnterContinuousTimeMode", lambda i: i.f.fmi3EnterContinuousTimeMode(i.c), set(), "any"),
        ("fmi3SetTime", lambda i: i.f.fmi3SetTime(i.c, 0.0), set(), "any"),
        # types these FMUs do not have: pythonfmu3 would abort the host (std::terminate)
        ("fmi3GetFloat32", lambda i: i.f.fmi3GetFloat32(i.c, n0, 0, None, 0), set(), "supported"),
        ("fmi3SetUInt8", lambda i: i.f.fmi3SetUInt8(i.c, n0, 0, None, 0), set(), "supported"),
        ("fmi3GetBinary", lambda i: i.f.fmi3GetBinary(i.c, n0, 0, None, None, 0), set(), "supported"),
        ("fmi3GetClock", lambda i: i.f.fmi3GetClock(i.c, n0, 0, None), set(), "any"),
        ("fmi3GetNumberOfVariableDependencies",
         lambda i: i.f.fmi3GetNumberOfVariableDependencies(i.c, 0, byref(c_size_t())), set(), "any"),
        ("fmi3GetOutputDerivatives", lambda i: i.f.fmi3GetOutputDerivatives(i.c, n0, 0, None, None, 0), set(), "any"),
    ]


@pytest.mark.parametrize("name", list(PROBES))
def test_every_function_in_every_state(raw, name):
    fmu = raw[name]
    out, inp, bad, _ = PROBES[name]
    fixed_param = fmu.vars[inp][2] == "parameter"
    for state in STATES:
        for fn, call, allowed, how in probes(out, inp):
            i = drive(fmu, state, bad)
            n = len(fmu.log)
            status = call(i)
            text = " | ".join(m for _, m in fmu.log[n:])
            refused = f"{fn} is not allowed in state {NAMED[state]}" in text if how == "state" else \
                f"{fn} is not supported" in text if how == "supported" else \
                (fn in text and ("not supported" in text or "not allowed" in text))
            if fn == "fmi3SetFloat64" and fixed_param and state == "step mode":
                assert status == ERROR and "a fixed parameter" in text, (name, state, fn, text)
            elif state in allowed:
                assert not refused, (name, state, fn, text)
                assert status in (OK, DISCARD) or (state == "error" and status == ERROR), \
                    (name, state, fn, status, text)
            else:
                assert status == ERROR and refused, (name, state, fn, status, text)
                m = len(fmu.log)                   # nothing changed: still the same state
                assert i.f.fmi3EnterEventMode(i.c) == ERROR and NAMED[state] in fmu.log[m][1], (name, state, fn)
            i.free()


def test_variability_causality_and_types_are_enforced(raw):
    fmu = raw["Reactor"]
    i = drive(fmu, "step mode", {})
    before = i.get_float64("Da1")[1]
    n = len(fmu.log)
    assert i.set_float64(Da1=5.0) == ERROR and "Da1) is a fixed parameter" in fmu.log[n][1]
    assert i.get_float64("Da1")[1] == before                             # unchanged
    n = len(fmu.log)
    assert i.set_float64(w1=1.0) == ERROR and "is an output" in fmu.log[n][1]
    n = len(fmu.log)
    assert i.set_float64(time=1.0) == ERROR and "(time)" in fmu.log[n][1]    # the independent variable
    vrs = (c_uint * 1)(999999)
    vals = (c_double * 1)()
    n = len(fmu.log)
    assert i.f.fmi3GetFloat64(i.c, vrs, 1, vals, 1) == ERROR and "value reference 999999 is unknown" in fmu.log[n][1]
    vrs[0] = 2147483647                     # the guard's own channel to the model: not a host's
    n = len(fmu.log)
    assert i.f.fmi3SetFloat64(i.c, vrs, 1, (c_double * 1)(0.0), 1) == ERROR and \
        "value reference 2147483647 is unknown" in fmu.log[n][1]
    assert i.f.fmi3SetFloat64(i.c, vrs, 1, (c_double * 3)(0.0, 1.0, 1e-3), 3) == ERROR     # as the guard sends it
    ints = (c_int32 * 1)()
    vrs[0] = i.vr("w1")
    n = len(fmu.log)
    assert i.f.fmi3GetInt32(i.c, vrs, 1, ints, 1) == ERROR and "is of type Float64" in fmu.log[n][1]
    vrs2 = (c_uint * 2)(i.vr("w1"), i.vr("w2"))
    n = len(fmu.log)
    assert i.f.fmi3GetFloat64(i.c, vrs2, 2, (c_double * 3)(), 3) == ERROR             # nValues != 2
    assert i.set_float64(u=0.5) == OK                                        # an input: any time
    i.free()
    i = drive(fmu, "instantiated", {})
    n = len(fmu.log)
    assert i.set_int32(model_form=7) == ERROR and "model_form = 7 is outside [0, 1]" in fmu.log[n][1]
    i.free()


def test_seed_is_range_checked_where_declared(raw):
    fmu = raw["Sensor"]
    i = drive(fmu, "instantiated", {})
    n = len(fmu.log)
    assert i.set_int32(seed=-1) == ERROR and "seed = -1 is outside [0, 2147483647]" in fmu.log[n][1]
    i.free()


@pytest.mark.parametrize("name", list(PROBES))
def test_configuration_errors_are_fmi3error_from_exit_initialization(raw, name):
    fmu = raw[name]
    out, inp, bad, words = PROBES[name]
    i = drive(fmu, "error", bad)
    text = " | ".join(m for s, m in fmu.log[-4:] if s >= ERROR)
    assert words in text, text
    i.free()


def test_unstable_gains_name_k1_and_never_read_as_nan(raw):
    fmu = raw["Controller"]
    i = drive(fmu, "error", {"k1": 2.0})
    status, value = i.get_float64("u")
    assert status == ERROR                            # never NaN with fmi3OK
    assert any("k1" in m and "Hurwitz" in m for _, m in fmu.log[-3:])
    i.free()


def test_a_failed_step_is_a_discard_in_step_mode_and_the_state_stays(raw):
    """FMI 3.0 (2.2.3): after fmi3Discard the FMU is where it was before the call, in Step Mode."""
    fmu = raw["Reactor"]
    i = drive(fmu, "step mode", {})
    before = i.get_float64("w1", "w2")[1]
    assert i.set_float64(u=math.inf) == OK
    status, event, terminate, early, last = i.do_step(0.0, 0.1)
    assert (status, event, terminate, early, last) == (DISCARD, False, False, False, 0.0), fmu.log[-2:]
    assert "u = inf is not finite" in fmu.log[-1][1]
    assert i.get_float64("w1", "w2")[1] == before
    assert i.set_float64(u=0.5) == OK and i.do_step(0.0, 0.1)[:5] == (OK, False, False, False, 0.1)
    i.free()


def test_the_hosts_tolerance_reaches_the_reactor_as_in_fmi2(raw, fmus):
    """pythonfmu3 drops the arguments of fmi3EnterInitializationMode; the guard hands them to the
    model: a tighter tolerance than rtol wins (as with fmi2SetupExperiment), a looser one does not."""
    from support.fmi_helpers import open_slave
    fmu = raw["Reactor"]
    got = {}
    for tol in (None, 1e-4, 1e-13):
        i = fmu.instance()
        assert i.set(Da1=3.0, Da2=2.0) == OK and i.enter_init(tolerance=tol) == OK and i.exit_init() == OK
        assert i.set_float64(u=0.8) == OK and i.do_step(0.0, 0.5)[0] == OK
        got[tol] = i.get_float64("w1", "w2")[1]
        i.free()
        with open_slave(fmus["Reactor"]) as s:            # the FMI 2.0 Reactor, the same experiment
            s.fmu.setupExperiment(tolerance=tol, startTime=0.0)
            s.fmu.enterInitializationMode()
            s.set(Da1=3.0, Da2=2.0)
            s.fmu.exitInitializationMode()
            s.set(u=0.8)
            s.fmu.doStep(0.0, 0.5)
            assert s.get("w1", "w2") == got[tol], tol
    assert got[1e-4] == got[None] != got[1e-13]
    i = fmu.instance()
    n = len(fmu.log)
    assert i.enter_init(tolerance=2.0) == ERROR and "0 < tolerance < 1" in fmu.log[n][1]
    i.free()


def test_the_master_names_the_component_function_and_reason(fmus3):
    system = System([Component("reactor", fmus3["Reactor"]), Component("controller", fmus3["Controller"])],
                    [Connection("reactor.w1", "controller.w1"), Connection("reactor.w2", "controller.w2"),
                     Connection("controller.u", "reactor.u")], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, parameters={"controller.k1": 2.0})
    e = info.value
    assert e.component == "controller" and e.function.startswith("fmi3") and e.status == ERROR
    assert "k1" in str(e) and "Hurwitz" in str(e)


# -- FMU states (the rest: tests/guard/test_guard_rules.py, for both versions) ---------------------------

def test_the_fmi2_and_fmi3_states_of_a_model_are_not_interchangeable(raw, fmus):
    from support.fmi_helpers import open_slave
    r = drive(raw["Reactor"], "step mode", {})
    with open_slave(fmus["Reactor"]) as s:
        s.init()
        two = bytes(s.fmu.serializeFMUstate(s.fmu.getFMUstate()))
    n = len(raw["Reactor"].log)
    status, _ = r.deserialize(two)
    assert status == ERROR and "not a serialized state" in raw["Reactor"].log[n][1]
    r.free()


# -- a C host ------------------------------------------------------------------------------

def _unzip(fmu, where):
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    return where


def _run_c_host(host, unzip, token, vrs, steps=50, h=0.02, valgrind=False, env=None):
    argv = [str(host), str(unzip / "binaries" / "x86_64-linux" / "Reactor.so"), token, str(unzip / "resources") + "/",
            str(steps), str(h), str(vrs["u"]), "0.6", str(vrs["w1"]), str(vrs["w2"])]
    if valgrind:
        argv = ["valgrind", "-q", "--error-exitcode=0"] + argv
    return subprocess.run(argv, env=env or {}, capture_output=True, text=True, timeout=600)


def test_a_c_host_without_libpython_gets_the_fmi2_numbers(raw, fmus3, fmus, c_host3, tmp_path):
    """env -i: no LD_PRELOAD, no PYTHONHOME; the guard loads a libpython itself. The rows are
    the FMI 2.0 Reactor's in fmpy, bit for bit (the C host prints 17 digits)."""
    from support.fmi_helpers import open_slave
    fmu = raw["Reactor"]
    vrs = {k: v[0] for k, v in fmu.vars.items()}
    done = _run_c_host(c_host3, _unzip(fmus3["Reactor"], tmp_path / "R"), fmu.token, vrs)
    assert done.returncode == 0, done.stderr
    rows = np.array([[float(x) for x in line.split()] for line in done.stdout.splitlines()])
    # lastSuccessfulTime = t + h
    assert rows.shape == (50, 3) and np.array_equal(rows[:, 2], np.arange(50) * 0.02 + 0.02)
    with open_slave(fmus["Reactor"]) as s:
        s.init(u=0.6)
        want = []
        for k in range(50):
            s.fmu.doStep(k * 0.02, 0.02)
            want.append(s.get("w1", "w2"))
    assert np.array_equal(rows[:, :2], np.array(want))


@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_the_exit_path_is_clean_in_a_c_host_under_valgrind(raw, fmus3, c_host3, tmp_path):
    from support.c_hosts import memory_errors as _memory_errors
    fmu = raw["Reactor"]
    vrs = {k: v[0] for k, v in fmu.vars.items()}
    unzip = _unzip(fmus3["Reactor"], tmp_path / "R")
    for env in ({"PYTHONMALLOC": "malloc"}, {"PYTHONMALLOC": "malloc", "FMU3_HOST_FINALIZE": "1"}):
        done = _run_c_host(c_host3, unzip, fmu.token, vrs, steps=3, valgrind=True, env=env)
        assert done.returncode == 0 and len(done.stdout.splitlines()) == 3, done.stderr[-2000:]
        assert _memory_errors(done.stderr) == [], (env, _memory_errors(done.stderr)[:2])
