"""The FMI 3.0 Reactor, Controller and LinearController as Model Exchange FMUs, behind the
guard (fmi3_guard.c) with ME's state machine and the same strictness as co-simulation: every
function in every state, the counts and values of the continuous states, the derivatives the
models' own equations give, FMU states that do not cross interfaces, the FMUs without
continuous states refused as Model Exchange; a C host without Python (env -i) and its exit path
under valgrind.

Oracles: the FMI 3.0.2 Model Exchange state machine (3.2: Instantiated, Initialization Mode,
Event Mode, Continuous-Time Mode, Terminated; the table in fmi3_guard.c, as the Reference FMUs'
fmi3Functions.c masks it), cstr_sfl's plant_rhs (the same plain-float equations)."""

import math
import shutil
import subprocess
import zipfile
from ctypes import byref, c_size_t

import pytest

from cstr_sfl.parameters import PlantParameters
from cstr_sfl.plant import plant_rhs
from support.guard3_harness import DISCARD, ERROR, OK, Fmu
from support.guard_api import PROBES

ME_FMUS = {"Reactor": 2, "Controller": 1, "LinearController": 1}  # name -> number of continuous states
STATES = ("instantiated", "initialization mode", "event mode", "continuous-time mode", "terminated", "error")
NAMED = {
    "instantiated": "Instantiated",
    "initialization mode": "Initialization Mode",
    "event mode": "Event Mode",
    "continuous-time mode": "Continuous-Time Mode",
    "terminated": "Terminated",
    "error": "Terminated (after fmi3Error)",
}
ALL = set(STATES)
ME_GETS = {"initialization mode", "event mode", "continuous-time mode", "terminated", "error"}
SETS = {"instantiated", "initialization mode", "event mode", "continuous-time mode"}


@pytest.fixture(scope="module")
def raw(fmus3):
    opened = {name: Fmu(fmus3[name]) for name in PROBES}
    yield opened
    for f in opened.values():
        f.close()


def drive(fmu, state, bad):
    """A Model Exchange instance of ``fmu`` in ``state`` (``bad``: a configuration
    fmi3ExitInitializationMode refuses, for "error")."""
    i = fmu.instance_me()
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
    if state == "continuous-time mode":
        assert i.continuous_time_mode() == OK, fmu.log[-3:]
    if state == "terminated":
        assert i.f.fmi3Terminate(i.c) == OK
    return i


def probes(n, out, inp):
    """(function name, call, states where the standard allows it, how a refusal is worded)."""
    count = c_size_t()
    return [
        ("fmi3SetDebugLogging", lambda i: i.f.fmi3SetDebugLogging(i.c, True, 0, None), ALL, "state"),
        ("fmi3EnterInitializationMode", lambda i: i.enter_init(), {"instantiated"}, "state"),
        ("fmi3ExitInitializationMode", lambda i: i.exit_init(), {"initialization mode"}, "state"),
        ("fmi3EnterEventMode", lambda i: i.event_mode(), {"continuous-time mode"}, "state"),
        ("fmi3EnterContinuousTimeMode", lambda i: i.continuous_time_mode(), {"event mode"}, "state"),
        ("fmi3CompletedIntegratorStep", lambda i: i.completed_step()[0], {"continuous-time mode"}, "state"),
        ("fmi3UpdateDiscreteStates", lambda i: i.update_discrete_states()[0], {"event mode"}, "state"),
        ("fmi3SetTime", lambda i: i.set_time(0.5), {"event mode", "continuous-time mode"}, "state"),
        ("fmi3SetContinuousStates", lambda i: i.set_states([0.3] * n), {"continuous-time mode"}, "state"),
        ("fmi3GetContinuousStates", lambda i: i.states(n)[0], ME_GETS, "state"),
        ("fmi3GetContinuousStateDerivatives", lambda i: i.derivatives(n)[0], ME_GETS, "state"),
        ("fmi3GetNominalsOfContinuousStates", lambda i: i.nominals(n)[0], ME_GETS, "state"),
        ("fmi3GetEventIndicators", lambda i: i.f.fmi3GetEventIndicators(i.c, None, 0), ME_GETS, "state"),
        ("fmi3GetNumberOfContinuousStates", lambda i: i.f.fmi3GetNumberOfContinuousStates(i.c, byref(count)), ALL, ""),
        ("fmi3Terminate", lambda i: i.f.fmi3Terminate(i.c), {"event mode", "continuous-time mode"}, "state"),
        ("fmi3GetFloat64", lambda i: i.get_float64(out)[0], ALL, "state"),
        ("fmi3SetFloat64", lambda i: i.set_float64(**{inp: 0.25}), SETS, "state"),
        ("fmi3GetFMUState", lambda i: i.get_state()[0], ALL, "state"),
        ("fmi3Reset", lambda i: i.f.fmi3Reset(i.c), ALL, "state"),
        # co-simulation's and what these FMUs never do
        ("fmi3DoStep", lambda i: i.do_step(0.0, 0.01)[0], set(), "supported"),
        ("fmi3EnterStepMode", lambda i: i.f.fmi3EnterStepMode(i.c), set(), "state"),
        ("fmi3EnterConfigurationMode", lambda i: i.f.fmi3EnterConfigurationMode(i.c), set(), "state"),
    ]


def refused(fn, state, how, text):
    if how == "state":
        return f"{fn} is not allowed in state {NAMED[state]}" in text
    return f"{fn} is not supported" in text


def still_in(i, fmu, state):
    """A call refused in every state leaves the instance in ``state``."""
    m = len(fmu.log)
    return i.f.fmi3EnterStepMode(i.c) == ERROR and NAMED[state] in fmu.log[m][1]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(ME_FMUS))
def test_every_function_in_every_state(raw, name):
    fmu = raw[name]
    out, inp, bad, _ = PROBES[name]
    fixed_param = fmu.vars[inp][2] == "parameter"
    for state in STATES:
        for fn, call, allowed, how in probes(ME_FMUS[name], out, inp):
            i = drive(fmu, state, bad)
            n = len(fmu.log)
            status = call(i)
            text = " | ".join(m for _, m in fmu.log[n:])
            if fn == "fmi3SetFloat64" and fixed_param and state in ("event mode", "continuous-time mode"):
                assert status == ERROR and "a fixed parameter" in text, (name, state, fn, text)
            elif state in allowed:
                assert not refused(fn, state, how or "state", text), (name, state, fn, text)
                assert status in (OK, DISCARD) or (state == "error" and status == ERROR), (name, state, fn, text)
            else:
                assert status == ERROR and refused(fn, state, how, text), (name, state, fn, status, text)
                assert still_in(i, fmu, state), (name, state, fn)  # nothing changed
            i.free()


def test_the_reactors_derivatives_are_its_equations(raw):
    fmu = raw["Reactor"]
    i = fmu.instance_me()
    assert i.set(Da1=2.0, Da2=0.5, model_form=1, w1_0=0.3, w2_0=0.7) == OK
    assert i.enter_init() == OK and i.set_float64(u=0.4) == OK
    a = PlantParameters(2.0, 0.5, 1).a
    assert i.derivatives(2) == (OK, list(plant_rhs(0.3, 0.7, 0.4, 2.0, 0.5, a)))  # in Initialization Mode too
    assert i.exit_init() == OK and i.continuous_time_mode() == OK
    assert i.states(2) == (OK, [0.3, 0.7])
    assert i.set_time(1.25) == OK and i.set_states([1.5, -0.25]) == OK
    want = list(plant_rhs(1.5, -0.25, 0.4, 2.0, 0.5, a))
    assert i.derivatives(2) == (OK, want)  # bit for bit: the same plain-float equations
    assert i.get_float64("der(w1)", "der(w2)", "w1", "w2") == (OK, want + [1.5, -0.25])
    assert i.get_float64("time") == (OK, [1.25])
    assert i.nominals(2) == (OK, [1.0, 1.0])
    assert i.completed_step() == (OK, False, False)
    assert i.event_mode() == OK
    assert i.update_discrete_states() == (OK, [False] * 5 + [0.0])
    i.free()


def test_the_controllers_integral_state_is_continuous(raw):
    fmu = raw["Controller"]
    i = fmu.instance_me()
    assert i.set(k0=-1.0, k1=-7.0, k2=-8.0) == OK  # with integral action: u depends on z
    assert i.enter_init() == OK and i.set_float64(w1=0.5, w2=0.4, w2d=1.0) == OK
    assert i.exit_init() == OK and i.continuous_time_mode() == OK
    assert i.derivatives(1) == (OK, [0.4 - 1.0])
    _, (u0,) = i.get_float64("u")
    assert i.set_states([2.0]) == OK and i.states(1) == (OK, [2.0])
    _, (u1,) = i.get_float64("u")
    assert u1 - u0 == pytest.approx(-1.0 * 2.0 / 1.0)  # k0 * dz / Da1
    i.free()


@pytest.mark.parametrize(
    "call,text",
    [
        (lambda i: i.set_states([0.1, 0.2, 0.3]), "nContinuousStates = 3, but this FMU has 2"),
        (lambda i: i.derivatives(1)[0], "nContinuousStates = 1, but this FMU has 2"),
        (lambda i: i.set_states([0.1, math.nan]), "state 1 is nan: need finite states"),
        (lambda i: i.set_states([math.inf, 0.1]), "state 0 is inf: need finite states"),
        (lambda i: i.set_time(math.nan), "time nan: need a finite time"),
        (lambda i: i.f.fmi3GetEventIndicators(i.c, None, 1), "nEventIndicators = 1, but this FMU has 0"),
        (lambda i: i.f.fmi3SetContinuousStates(i.c, None, 2), "NULL array"),
        (lambda i: i.f.fmi3CompletedIntegratorStep(i.c, True, None, None), "NULL out-argument"),
        (lambda i: i.do_step(0.0, 0.1)[0], "co-simulation only; this is a Model Exchange instance"),
    ],
)
def test_wrong_counts_values_and_calls_are_refused_and_change_nothing(raw, call, text):
    fmu = raw["Reactor"]
    i = drive(fmu, "continuous-time mode", {})
    n = len(fmu.log)
    assert call(i) == ERROR
    assert text in " | ".join(m for _, m in fmu.log[n:])
    assert i.states(2) == (OK, [0.1, 0.1]) and i.set_states([0.2, 0.3]) == OK  # still Continuous-Time Mode
    i.free()


def test_a_configuration_error_is_the_derivatives_error(raw):
    fmu = raw["Reactor"]
    i = drive(fmu, "error", {"Da1": 0.0})
    n = len(fmu.log)
    assert i.derivatives(2)[0] == ERROR
    assert "Da1 = 0.0" in " | ".join(m for _, m in fmu.log[n:])
    i.free()


@pytest.mark.parametrize("name", ["Reference", "Sensor"])
def test_fmus_without_continuous_states_are_refused_as_model_exchange(raw, name):
    fmu = raw[name]
    n = len(fmu.log)
    assert fmu.instantiate_me() is None
    assert "this FMU is for co-simulation only (no <ModelExchange>" in " | ".join(m for _, m in fmu.log[n:])


def test_fmu_states_do_not_cross_interfaces_and_restore_the_mode(raw):
    fmu = raw["Reactor"]
    cs = fmu.instance("cs")
    assert cs.enter_init() == OK and cs.exit_init() == OK and cs.set_float64(u=0.5) == OK
    assert cs.do_step(0.0, 0.1)[0] == OK
    _, cs_state = cs.get_state()
    me = drive(fmu, "continuous-time mode", {})
    n = len(fmu.log)
    assert me.f.fmi3SetFMUState(me.c, cs_state) == ERROR
    assert "the state was taken in Step Mode, which this instance's interface does not have" in fmu.log[n][1]
    assert me.set_states([0.25, 0.75]) == OK and me.set_time(2.0) == OK
    _, me_state = me.get_state()
    data = me.serialize(me_state)
    n = len(fmu.log)
    assert cs.f.fmi3SetFMUState(cs.c, me_state) == ERROR and "Continuous-Time Mode" in fmu.log[n][1]
    fresh = fmu.instance_me("fresh")  # a fresh instance, as a host restoring a saved run
    status, restored = fresh.deserialize(data)
    assert status == OK and fresh.f.fmi3SetFMUState(fresh.c, restored) == OK, fmu.log[-3:]
    assert fresh.states(2) == (OK, [0.25, 0.75]) and fresh.get_float64("time") == (OK, [2.0])
    assert fresh.set_states([0.5, 0.5]) == OK  # in Continuous-Time Mode, as it was taken
    for i in (cs, me, fresh):
        i.free()


# -- a C host (no Python in it) ---------------------------------------------------------------


def _unzip(fmu, where):
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    return where


def _run_me_host(host, unzip, token, u_vr, steps=40, h=0.05, valgrind=False, env=None):
    argv = [
        str(host),
        str(unzip / "binaries" / "x86_64-linux" / "Reactor.so"),
        token,
        str(unzip / "resources") + "/",
        str(steps),
        str(h),
        str(u_vr),
        "0.6",
    ]
    if valgrind:
        argv = ["valgrind", "-q", "--error-exitcode=0"] + argv
    return subprocess.run(argv, env=env or {}, capture_output=True, text=True, timeout=600)


def test_a_c_host_without_libpython_integrates_the_reactors_equations(raw, fmus3, c_host3_me, tmp_path):
    """env -i: the guard loads a libpython itself. The host's forward Euler over the FMU's
    derivatives is the same Euler over plant_rhs, bit for bit (the host prints 17 digits)."""
    fmu = raw["Reactor"]
    done = _run_me_host(c_host3_me, _unzip(fmus3["Reactor"], tmp_path / "R"), fmu.token, fmu.vars["u"][0])
    assert done.returncode == 0, done.stderr
    rows = [[float(x) for x in line.split()] for line in done.stdout.splitlines()]
    a = PlantParameters(1.0, 1.0, 0).a
    w, want = (0.1, 0.1), []
    for _ in range(40):
        d = plant_rhs(w[0], w[1], 0.6, 1.0, 1.0, a)
        w = (w[0] + 0.05 * d[0], w[1] + 0.05 * d[1])
        want.append(list(w))
    assert rows == want


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_the_model_exchange_exit_path_is_clean_under_valgrind(raw, fmus3, c_host3_me, tmp_path):
    from support.c_hosts import memory_errors

    fmu = raw["Reactor"]
    unzip = _unzip(fmus3["Reactor"], tmp_path / "R")
    for env in ({"PYTHONMALLOC": "malloc"}, {"PYTHONMALLOC": "malloc", "FMU3_HOST_FINALIZE": "1"}):
        done = _run_me_host(c_host3_me, unzip, fmu.token, fmu.vars["u"][0], steps=3, valgrind=True, env=env)
        assert done.returncode == 0 and len(done.stdout.splitlines()) == 3, done.stderr[-2000:]
        assert memory_errors(done.stderr) == [], (env, memory_errors(done.stderr)[:2])


def test_the_reactors_own_tolerance_is_refused_in_model_exchange(raw):
    """rtol is the internal integrator's (co-simulation): not applied in Model Exchange, refused."""
    fmu = raw["Reactor"]
    i = fmu.instance_me()
    assert i.set_float64(rtol=1e-6) == OK and i.enter_init() == OK
    n = len(fmu.log)
    assert i.exit_init() == ERROR
    assert "rtol = 1e-06 is not applied in Model Exchange" in " | ".join(m for _, m in fmu.log[n:])
    i.free()
    cs = fmu.instance("cs")  # the same value in co-simulation: applied
    assert cs.set_float64(rtol=1e-6) == OK and cs.enter_init() == OK and cs.exit_init() == OK
    cs.free()
