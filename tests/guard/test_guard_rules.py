"""The FMUs keep the FMI rules to the letter - the FMI 2.0 set (the guard in front of
pythonfmu's binary) and the FMI 3.0 set (fmi3_guard.c in front of pythonfmu3) through the same
tests, each test run for each version where the question is the same: every co-simulation
function in every state, variability, causality, types and ranges, configuration errors from
fmiXExitInitializationMode, no NaN with OK, the master's error, FMU states (foreign, made up,
crafted, fuzzed). Then what one version alone has: FMI 2.0 the rule table, a C host of the
rules, a Ctrl-C in the guard's cleanup, the guard built from its source; FMI 3.0 a failed step
a Discard, the host's tolerance, a C host without libpython (also under valgrind).

Oracles: the FMI 2.0 state machine and the FMI 3.0.2 co-simulation state machine (4.2.1 with
the common states of 2.3, the table in fmi3_guard.c), the FMI 2.0 set's answers to the same
questions, valgrind (issues 12 and 22)."""

import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref, c_double, c_int, c_int32, c_size_t, c_uint, c_void_p
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cosim
from cosim import Component, Connection, System
from support.guard3_harness import DISCARD, ERROR, OK, Fmu as Fmu3
from support.guard_api import PROBES, VERSIONS
from support.guard_harness import Fmu
from support.state_envelope import envelope, payload as payload_of

ROOT = Path(__file__).resolve().parents[2]
GUARD_DIR = ROOT / "build_scripts" / "cstr_cosim" / "fmu_build" / "guard"

# OK, DISCARD, ERROR are 0, 2, 3 in both versions
STATES2 = ("instantiated", "initialization mode", "step mode (stepComplete)", "terminated", "error")
STATES3 = ("instantiated", "initialization mode", "step mode", "terminated", "error")
# the FMI 3.0 guard's names of those states (its messages)
NAMED3 = {
    "instantiated": "Instantiated",
    "initialization mode": "Initialization Mode",
    "step mode": "Step Mode",
    "terminated": "Terminated",
    "error": "Terminated (after fmi3Error)",
}


@pytest.fixture(scope="module")
def raw2(fmus):
    opened = {name: Fmu(fmus[name]) for name in PROBES}
    yield opened
    for f in opened.values():
        f.close()


@pytest.fixture(scope="module")
def raw3(fmus3):
    opened = {name: Fmu3(fmus3[name]) for name in PROBES}
    yield opened
    for f in opened.values():
        f.close()


# -- FMI 2.0: driving an instance into a state, the functions probed -----------------------


def drive2(fmu, state, bad):
    i = fmu.instance()
    if state == "instantiated":
        return i
    assert i.setup() == 0 and i.f.fmi2EnterInitializationMode(i.c) == 0
    if state == "initialization mode":
        return i
    if state == "error":
        assert i.set(**bad) == 0, fmu.log[-3:]
        assert i.f.fmi2ExitInitializationMode(i.c) == 3
        return i
    assert i.f.fmi2ExitInitializationMode(i.c) == 0, fmu.log[-3:]
    if state == "terminated":
        assert i.f.fmi2Terminate(i.c) == 0
    return i


def probes2(out, inp):
    """(function name, call, states where the standard allows it)."""
    real = c_double()
    flag = c_int()
    return [
        ("fmi2SetDebugLogging", lambda i: i.f.fmi2SetDebugLogging(i.c, 1, 0, None), set(STATES2)),
        ("fmi2SetupExperiment", lambda i: i.setup(), {"instantiated"}),
        ("fmi2EnterInitializationMode", lambda i: i.f.fmi2EnterInitializationMode(i.c), {"instantiated"}),
        ("fmi2ExitInitializationMode", lambda i: i.f.fmi2ExitInitializationMode(i.c), {"initialization mode"}),
        ("fmi2DoStep", lambda i: i.f.fmi2DoStep(i.c, 0.0, 0.01, 1), {"step mode (stepComplete)"}),
        ("fmi2Terminate", lambda i: i.f.fmi2Terminate(i.c), {"step mode (stepComplete)"}),
        (
            "fmi2GetReal",
            lambda i: i.get_real(out)[0],
            {"initialization mode", "step mode (stepComplete)", "terminated", "error"},
        ),
        (
            "fmi2SetReal",
            lambda i: i.set_real(**{inp: 0.25}),
            {"instantiated", "initialization mode", "step mode (stepComplete)"},
        ),
        ("fmi2GetFMUstate", lambda i: i.get_state()[0], set(STATES2)),
        (
            "fmi2GetRealStatus",
            lambda i: i.f.fmi2GetRealStatus(i.c, 2, byref(real)),
            {"step mode (stepComplete)", "terminated"},
        ),
        (
            "fmi2GetBooleanStatus",
            lambda i: i.f.fmi2GetBooleanStatus(i.c, 3, byref(flag)),
            {"step mode (stepComplete)", "terminated"},
        ),
        ("fmi2CancelStep", lambda i: i.f.fmi2CancelStep(i.c), set()),
        ("fmi2GetInteger", lambda i: i.f.fmi2GetInteger(i.c, None, 0, None), GETS2),
        ("fmi2GetBoolean", lambda i: i.f.fmi2GetBoolean(i.c, None, 0, None), GETS2),
        ("fmi2GetString", lambda i: i.f.fmi2GetString(i.c, None, 0, None), GETS2),
        ("fmi2SetInteger", lambda i: i.f.fmi2SetInteger(i.c, None, 0, None), SETS2),
        ("fmi2SetBoolean", lambda i: i.f.fmi2SetBoolean(i.c, None, 0, None), SETS2),
        ("fmi2SetString", lambda i: i.f.fmi2SetString(i.c, None, 0, None), SETS2),
        ("fmi2GetStatus", lambda i: i.f.fmi2GetStatus(i.c, 0, byref(flag)), STATUS2),
        ("fmi2GetIntegerStatus", lambda i: i.f.fmi2GetIntegerStatus(i.c, 0, byref(flag)), STATUS2),
        ("fmi2SetRealInputDerivatives", lambda i: i.f.fmi2SetRealInputDerivatives(i.c, None, 0, None, None), set()),
        ("fmi2GetRealOutputDerivatives", lambda i: i.f.fmi2GetRealOutputDerivatives(i.c, None, 0, None, None), set()),
        (
            "fmi2GetDirectionalDerivative",
            lambda i: i.f.fmi2GetDirectionalDerivative(i.c, None, 0, None, 0, None, None),
            set(),
        ),
        ("fmi2SerializedFMUstateSize", _serialized_size2, set(STATES2)),
        ("fmi2Reset", lambda i: i.f.fmi2Reset(i.c), set(STATES2)),
    ]


GETS2 = {"initialization mode", "step mode (stepComplete)", "terminated", "error"}
SETS2 = {"instantiated", "initialization mode", "step mode (stepComplete)"}
STATUS2 = {"step mode (stepComplete)", "terminated"}


def _serialized_size2(i):
    status, s = i.get_state()
    if status != 0:
        return status
    from ctypes import c_size_t

    n = c_size_t()
    return i.f.fmi2SerializedFMUstateSize(i.c, s, byref(n))


# -- FMI 3.0: driving an instance into a state, the functions probed -----------------------


def drive3(fmu, state, bad):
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


def _serialized_size3(i):
    status, s = i.get_state()
    if status != OK:
        return status
    n = c_size_t()
    return i.f.fmi3SerializedFMUStateSize(i.c, s, byref(n))


ALL3 = set(STATES3)
GETS3 = {"instantiated", "initialization mode", "step mode", "terminated", "error"}
SETS3 = {"instantiated", "initialization mode", "step mode"}


def probes3(out, inp):
    """(function name, call, states where the standard allows it, how a refusal is worded)."""
    n0 = (c_uint * 0)()
    return [
        ("fmi3SetDebugLogging", lambda i: i.f.fmi3SetDebugLogging(i.c, True, 0, None), ALL3, "state"),
        ("fmi3EnterInitializationMode", lambda i: i.enter_init(), {"instantiated"}, "state"),
        ("fmi3ExitInitializationMode", lambda i: i.exit_init(), {"initialization mode"}, "state"),
        ("fmi3DoStep", _do_step, {"step mode"}, "state"),
        ("fmi3Terminate", lambda i: i.f.fmi3Terminate(i.c), {"step mode"}, "state"),
        ("fmi3GetFloat64", lambda i: i.get_float64(out)[0], GETS3, "state"),
        ("fmi3SetFloat64", lambda i: i.set_float64(**{inp: 0.25}), SETS3, "state"),
        ("fmi3GetInt32", lambda i: i.f.fmi3GetInt32(i.c, n0, 0, None, 0), GETS3, "state"),
        ("fmi3SetInt32", lambda i: i.f.fmi3SetInt32(i.c, n0, 0, None, 0), SETS3, "state"),
        ("fmi3GetFMUState", lambda i: i.get_state()[0], ALL3, "state"),
        ("fmi3SerializedFMUStateSize", _serialized_size3, ALL3, "state"),
        ("fmi3Reset", lambda i: i.f.fmi3Reset(i.c), ALL3, "state"),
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
        (
            "fmi3GetNumberOfVariableDependencies",
            lambda i: i.f.fmi3GetNumberOfVariableDependencies(i.c, 0, byref(c_size_t())),
            set(),
            "any",
        ),
        ("fmi3GetOutputDerivatives", lambda i: i.f.fmi3GetOutputDerivatives(i.c, n0, 0, None, None, 0), set(), "any"),
    ]


# -- one version's answers to the common questions -----------------------------------------


class Fmi2:
    number, fixture, raw = 2, "fmus", "raw2"
    states, step_mode = STATES2, "step mode (stepComplete)"
    set_float_fn, get_float, set_int = "fmi2SetReal", "get_real", "set_integer"
    drive = staticmethod(drive2)

    @staticmethod
    def probes(out, inp):
        """(function name, call, states where the standard allows it, how a refusal is worded)."""
        return [(fn, call, allowed, None) for fn, call, allowed in probes2(out, inp)]

    @staticmethod
    def refused(fn, state, allowed, how, text):
        return (
            f"{fn} is not allowed in state {state}" in text
            or (fn == "fmi2CancelStep" and "fmi2CancelStep is not allowed" in text)
            or (not allowed and f"{fn} is not supported" in text)
        )

    @staticmethod
    def still_in(i, fmu, state):
        """A call refused in any state leaves the instance in ``state``."""
        m = len(fmu.log)
        return i.f.fmi2CancelStep(i.c) == ERROR and state in fmu.log[m][1]


class Fmi3:
    number, fixture, raw = 3, "fmus3", "raw3"
    states, step_mode = STATES3, "step mode"
    set_float_fn, get_float, set_int = "fmi3SetFloat64", "get_float64", "set_int32"
    drive = staticmethod(drive3)
    probes = staticmethod(probes3)

    @staticmethod
    def refused(fn, state, allowed, how, text):
        return (
            f"{fn} is not allowed in state {NAMED3[state]}" in text
            if how == "state"
            else f"{fn} is not supported" in text
            if how == "supported"
            else (fn in text and ("not supported" in text or "not allowed" in text))
        )

    @staticmethod
    def still_in(i, fmu, state):
        m = len(fmu.log)
        return i.f.fmi3EnterEventMode(i.c) == ERROR and NAMED3[state] in fmu.log[m][1]


@pytest.fixture(scope="module", params=[Fmi2, Fmi3], ids=["fmi2", "fmi3"])
def rules(request):
    """(the version's answers, {name: opened FMU}) for the tests both versions go through."""
    return request.param, request.getfixturevalue(request.param.raw)


# -- both versions ---------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", list(PROBES))
def test_every_function_in_every_state(rules, name):
    v, raw = rules
    fmu = raw[name]
    out, inp, bad, _ = PROBES[name]
    fixed_param = fmu.vars[inp][2] == "parameter"
    for state in v.states:
        for fn, call, allowed, how in v.probes(out, inp):
            i = v.drive(fmu, state, bad)
            n = len(fmu.log)
            status = call(i)
            text = " | ".join(m for _, m in fmu.log[n:])
            refused = v.refused(fn, state, allowed, how, text)
            if fn == v.set_float_fn and fixed_param and state == v.step_mode:
                assert status == ERROR and "a fixed parameter" in text, (name, state, fn, text)
            elif state in allowed:
                assert not refused, (name, state, fn, text)
                assert status in (OK, DISCARD) or (state == "error" and status == ERROR), (
                    name,
                    state,
                    fn,
                    status,
                    text,
                )
            else:
                assert status == ERROR and refused, (name, state, fn, status, text)
                assert v.still_in(i, fmu, state), (name, state, fn)  # nothing changed
            i.free()


def test_seed_is_range_checked_where_declared(rules):
    v, raw = rules
    fmu = raw["Sensor"]
    i = v.drive(fmu, "instantiated", {})
    n = len(fmu.log)
    assert getattr(i, v.set_int)(seed=-1) == ERROR and "seed = -1 is outside [0, 2147483647]" in fmu.log[n][1]
    i.free()


@pytest.mark.parametrize("name", list(PROBES))
def test_configuration_errors_are_an_error_from_exit_initialization(rules, name):
    v, raw = rules
    fmu = raw[name]
    out, inp, bad, words = PROBES[name]
    i = v.drive(fmu, "error", bad)
    text = " | ".join(m for s, m in fmu.log[-4:] if s >= ERROR)
    assert words in text, text
    i.free()


def test_unstable_gains_name_k1_and_never_read_as_nan(rules):
    v, raw = rules
    fmu = raw["Controller"]
    i = v.drive(fmu, "error", {"k1": 2.0})
    status, value = getattr(i, v.get_float)("u")
    assert status == ERROR  # never NaN with fmiXOK
    assert any("k1" in m and "Hurwitz" in m for _, m in fmu.log[-3:])
    i.free()


def test_the_master_names_the_component_function_and_reason(rules, request):
    v, _ = rules
    fmus = request.getfixturevalue(v.fixture)
    system = System(
        [Component("reactor", fmus["Reactor"]), Component("controller", fmus["Controller"])],
        [
            Connection("reactor.w1", "controller.w1"),
            Connection("reactor.w2", "controller.w2"),
            Connection("controller.u", "reactor.u"),
        ],
        stop_time=1.0,
        step_size=0.1,
    )
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, parameters={"controller.k1": 2.0})
    e = info.value
    assert e.component == "controller" and e.function.startswith(f"fmi{v.number}") and e.status == ERROR
    assert "k1" in str(e) and "Hurwitz" in str(e)


# -- FMU states (both versions: tests/support/guard_api.py) ------------------------------------


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def versioned(request):
    """(the version's raw-host interface, {name: opened FMU}) of Reactor and Controller."""
    api = VERSIONS[request.param]
    fmus = request.getfixturevalue(api.fixture)
    opened = {name: api.Fmu(fmus[name]) for name in ("Reactor", "Controller")}
    yield api, opened
    for f in opened.values():
        f.close()


def test_foreign_made_up_and_crafted_states_are_refused(versioned):
    api, raw = versioned
    reactor, controller = raw["Reactor"], raw["Controller"]
    r, c = api.stepping(reactor), api.stepping(controller)
    before = api.reals(r, "w1", "w2")
    _, cstate = c.get_state()
    n = len(reactor.log)
    assert api.set_state(r, cstate) == 3 and "not a live FMU state of this FMU" in reactor.log[n][1]
    assert api.set_state(r, c_void_p(0xDEADBEEF)) == 3
    assert api.reals(r, "w1", "w2") == before
    # serialized bytes of the other FMU, garbage, truncated
    cbytes = c.serialize(cstate)
    for data, words in (
        (cbytes, "belongs to another FMU"),
        (b"garbage" * 20, "are not a serialized state"),
        (r.serialize(r.get_state()[1])[:-3], "truncated"),
    ):
        n = len(reactor.log)
        status, _ = r.deserialize(data)
        assert status == 3 and words in reactor.log[n][1], reactor.log[n:]
    # a crafted state with a valid envelope: the model checks it completely
    _, rstate = r.get_state()
    good = r.serialize(rstate)
    payload = json.loads(payload_of(good))
    payload["w1"] = "a string"
    crafted = envelope(good, json.dumps(payload).encode())
    status, s = r.deserialize(crafted)
    assert status == 0
    n = len(reactor.log)
    assert api.set_state(r, s) == 3 and "setFMUstate refused" in " ".join(m for _, m in reactor.log[n:])
    assert api.reals(r, "w1", "w2") == before
    assert api.step(r, 0.0, 0.01) == 0  # no Python exception was left set
    r.free()
    c.free()


@pytest.fixture(scope="module")
def reactor_state(versioned):
    api, raw = versioned
    fmu = raw["Reactor"]
    i = api.stepping(fmu)
    assert api.step(i, 0.0, 0.05) == 0
    _, s = i.get_state()
    data = i.serialize(s)
    yield api, fmu, i, data
    i.free()


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(cut=st.integers(0, 400), flips=st.lists(st.tuples(st.integers(0, 10**6), st.integers(1, 255)), max_size=4))
def test_fuzzed_serialized_states_are_refused_or_exact(reactor_state, cut, flips):
    api, fmu, i, data = reactor_state
    mutated = bytearray(data[: len(data) - cut] if cut < len(data) else b"")
    for pos, x in flips:
        if mutated:
            mutated[pos % len(mutated)] ^= x
    before = api.reals(i, "w1", "w2")
    status, s = i.deserialize(bytes(mutated))
    if bytes(mutated) == data:
        assert status == 0
    else:
        assert status == 3
    assert api.reals(i, "w1", "w2") == before


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    changes=st.dictionaries(
        st.sampled_from(["w1", "w2", "Da1", "time", "__guid__", "__format__", "_h_next", "bogus", "_initialized"]),
        st.one_of(
            st.none(),
            st.booleans(),
            st.integers(-5, 5),
            st.floats(allow_nan=False),
            st.text(max_size=5),
            st.lists(st.integers(), max_size=2),
        ),
        min_size=1,
        max_size=3,
    )
)
def test_fuzzed_crafted_states_are_checked_completely(reactor_state, changes):
    api, fmu, i, data = reactor_state
    payload = json.loads(payload_of(data))
    crafted = dict(payload, **changes)
    status, s = i.deserialize(envelope(data, json.dumps(crafted).encode()))
    assert status == 0
    before = api.reals(i, "w1", "w2")
    status = api.set_state(i, s)
    known = set(payload)  # "time" is a variable of the FMI 3.0 Reactor only
    initialized = changes.get("_initialized", True)
    valid = not (set(changes) - known) and all(
        (v == payload[k] and type(v) is type(payload[k]))
        if k in ("__guid__", "__format__")
        else _same(payload[k], v) and _allowed(k, v, initialized)
        for k, v in changes.items()
    )
    if not valid:
        assert status == 3 and api.reals(i, "w1", "w2") == before, (changes, fmu.log[-2:])
    else:
        assert status == 0, (changes, fmu.log[-2:])
    api.free_state(i, s)
    _, original = i.deserialize(data)  # put the original back
    assert api.set_state(i, original) == 0
    api.free_state(i, original)


def _allowed(name, value, initialized):
    """Whether the Reactor takes ``value`` for ``name`` in a state (of the right kind): what
    only the model computes is finite (a step never leaves it else), the step hint >= 0, and
    Da1 > 0 (exit_initialization_mode's rule) in a state of an initialized instance."""
    if name in ("w1", "w2", "time", "_h_next") and not math.isfinite(value):
        return False
    if name == "_h_next":
        return value >= 0
    if name == "Da1" and initialized:
        return math.isfinite(value) and value > 0
    return True


def _same(old, new):
    """Whether the FMU must accept ``new`` where its state holds ``old`` (same kind of value;
    the GUID and format exactly)."""
    if isinstance(old, bool) or isinstance(new, bool):
        return isinstance(old, bool) and isinstance(new, bool)
    if isinstance(old, float):
        return isinstance(new, (int, float))
    if isinstance(old, int):
        return isinstance(new, int)
    return old == new if isinstance(old, str) else type(old) is type(new)


# -- FMI 2.0 only: host safety --------------------------------------------------------------


@pytest.fixture(scope="module")
def c_hosts(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    assert cc, "a C compiler is needed for the non-Python host tests"
    d = tmp_path_factory.mktemp("hosts")
    for src in ("fmu_host.c", "fmu_rules_host.c"):
        subprocess.run(
            [cc, "-O2", "-o", str(d / src[:-2]), str(ROOT / "tests" / "c_host" / src), "-ldl", "-lpthread"], check=True
        )
    return d


def _unzip(fmu, where):
    with zipfile.ZipFile(fmu) as z:
        z.extractall(where)
    return where


def test_rules_in_a_c_host(fmus, c_hosts, tmp_path):
    unzip = _unzip(fmus["Reactor"], tmp_path / "Reactor")
    raw_fmu = Fmu(fmus["Reactor"])
    vr = {k: v[0] for k, v in raw_fmu.vars.items()}
    raw_fmu.close()
    env = {}  # as env -i: the FMU finds its libpython itself
    proc = subprocess.run(
        [
            str(c_hosts / "fmu_rules_host"),
            str(unzip / "binaries" / "linux64" / "Reactor.so"),
            raw_guid(unzip),
            (unzip / "resources").as_uri(),
            str(vr["Da1"]),
            str(vr["w1"]),
            str(vr["u"]),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    got = dict(line.split(" = ") for line in proc.stdout.splitlines())
    assert got == {
        "doStep before init": "3",
        "getReal unknown vr": "3",
        "setReal Da1 after init": "3",
        "setReal output": "3",
        "setReal u": "0",
        "doStep": "0",
        "deserialize garbage": "3",
        "doStep after terminate": "3",
        "getReal after terminate": "0",
    }, proc.stdout


_INTERRUPTED_HOST = """
import sys, fmpy
from fmpy.fmi2 import FMU2Slave
md = fmpy.read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="r")
fmu.instantiate(); fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode(); fmu.exitInitializationMode(); fmu.doStep(0.0, 0.01); fmu.terminate()
armed = [True]
import os.path
realpath = os.path.realpath
def ctrl_c_in_the_cleanup(path, *args, **kwargs):  # the guard's cleanup code calls realpath
    if armed[0]:
        armed[0] = False
        raise KeyboardInterrupt
    return realpath(path, *args, **kwargs)
os.path.realpath = ctrl_c_in_the_cleanup
try:
    fmu.freeInstance()
    for _ in range(10 ** 6):
        pass
except KeyboardInterrupt:
    print("interrupted", armed[0])
    sys.exit(130)
print("not interrupted", armed[0])
"""


@pytest.mark.parametrize("how", ["-c", "-m"])
def test_a_ctrl_c_in_the_guards_cleanup_reaches_the_host(fmus, tmp_path, how):
    """The guard runs Python code when the last instance is freed; a Ctrl-C that lands in it
    was printed as a traceback and lost (cstr-cosim run then ended with exit 0, about 1 in 10
    Ctrl-Cs at that moment). It reaches the host's main thread as KeyboardInterrupt, and the
    host's own exit status stands: run as ``python -m`` (as ``python -m cstr_cosim``), the
    host ended by SIGINT after exiting 130 while the guard ran its code with PyRun_String,
    which leaves the KeyboardInterrupt in the interpreter's flag for Py_RunMain."""
    (tmp_path / "interrupted_host.py").write_text(_INTERRUPTED_HOST)
    argv = [sys.executable, "-c", _INTERRUPTED_HOST] if how == "-c" else [sys.executable, "-m", "interrupted_host"]
    proc = subprocess.run([*argv, str(fmus["Reactor"])], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert (proc.returncode, proc.stdout.strip()) == (130, "interrupted False"), (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr


def raw_guid(unzip):
    import xml.etree.ElementTree as ET

    return ET.parse(unzip / "modelDescription.xml").getroot().get("guid")


# The exit path (valgrind) and hosts without libpython: tests/hosts/test_c_host.py.


@pytest.mark.slow
def test_guard_binary_is_built_from_its_source(tmp_path):
    cc = shutil.which("cc")
    recorded = (GUARD_DIR / "compiler.txt").read_text().strip()
    version = cc and subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    if cc is None or version != recorded:
        pytest.skip("a different compiler than the one that built the shipped guard")
    out, out3 = tmp_path / "guard.so", tmp_path / "guard3.so"
    subprocess.run(["sh", str(GUARD_DIR / "build_guard.sh"), str(out), str(out3)], check=True)
    assert out.read_bytes() == (GUARD_DIR / "fmi_guard_linux64.so").read_bytes()
    assert out3.read_bytes() == (GUARD_DIR / "fmi3_guard_linux64.so").read_bytes()


# -- FMI 2.0 only: variability and types, the rule table ---------------------------------


def test_variability_causality_and_types_are_enforced_fmi2(raw2):
    fmu = raw2["Reactor"]
    i = drive2(fmu, "step mode (stepComplete)", {})
    before = i.get_real("Da1")[1]
    n = len(fmu.log)
    assert i.set_real(Da1=5.0) == 3 and "Da1) is a fixed parameter" in fmu.log[n][1]
    assert i.get_real("Da1")[1] == before  # unchanged
    n = len(fmu.log)
    assert i.set_real(w1=1.0) == 3 and "is an output" in fmu.log[n][1]
    vrs = (c_uint * 1)(999999)
    vals = (c_double * 1)()
    n = len(fmu.log)
    assert i.f.fmi2GetReal(i.c, vrs, 1, vals) == 3 and "value reference 999999 is unknown" in fmu.log[n][1]
    ints = (c_int * 1)()
    vrs[0] = i.vr("w1")
    n = len(fmu.log)
    assert i.f.fmi2GetInteger(i.c, vrs, 1, ints) == 3 and "is of type Real" in fmu.log[n][1]
    assert i.set_real(u=0.5) == 0  # an input: any time
    i.free()
    i = drive2(fmu, "instantiated", {})
    n = len(fmu.log)
    assert i.set_integer(model_form=7) == 3 and "model_form = 7 is outside [0, 1]" in fmu.log[n][1]
    i.free()


def test_a_rule_table_the_guard_cannot_read_refuses_the_set(fmus):
    """The rules come from the build's table (fmi_guard.txt): a rule number it has no text for,
    beyond its table, or a malformed rule line never lets a set through - the set is refused
    as "not settable" - and what the table allows stays allowed."""
    import re

    fmu = Fmu(fmus["Reactor"])
    try:
        table = fmu.dir / "resources" / "fmi_guard.txt"
        text = re.sub(r"(?m)^r 5 .*\n", "", table.read_text())  # no text for rule 5
        text = re.sub(r"(?m)^v (\d+) R 0 (\d+) (.*) Da1$", r"v \1 R 9 \2 \3 Da1", text)  # beyond
        text = re.sub(r"(?m)^v (\d+) R 0 (\d+) (.*) w1_0$", r"v \1 R 5 \2 \3 w1_0", text)  # no text
        assert re.search(r"(?m)^v \d+ R 9 .* Da1$", text) and re.search(r"(?m)^v \d+ R 5 .* w1_0$", text)
        table.write_text(text + "r 99 beyond the table\nr x malformed\n")
        i = fmu.instance()
        for name in ("Da1", "w1_0"):
            n = len(fmu.log)
            assert i.set_real(**{name: 2.0}) == 3, name
            assert f"({name}) is not settable (state instantiated)" in fmu.log[n][1], fmu.log[n:]
        assert i.set_real(Da2=0.5) == 0 and i.set_real(u=0.1) == 0
        i.free()
    finally:
        fmu.close()


# -- FMI 3.0 only ----------------------------------------------------------------------------


def test_variability_causality_and_types_are_enforced_fmi3(raw3):
    fmu = raw3["Reactor"]
    i = drive3(fmu, "step mode", {})
    before = i.get_float64("Da1")[1]
    n = len(fmu.log)
    assert i.set_float64(Da1=5.0) == ERROR and "Da1) is a fixed parameter" in fmu.log[n][1]
    assert i.get_float64("Da1")[1] == before  # unchanged
    n = len(fmu.log)
    assert i.set_float64(w1=1.0) == ERROR and "is an output" in fmu.log[n][1]
    n = len(fmu.log)
    assert i.set_float64(time=1.0) == ERROR and "(time)" in fmu.log[n][1]  # the independent variable
    vrs = (c_uint * 1)(999999)
    vals = (c_double * 1)()
    n = len(fmu.log)
    assert i.f.fmi3GetFloat64(i.c, vrs, 1, vals, 1) == ERROR and "value reference 999999 is unknown" in fmu.log[n][1]
    vrs[0] = 2147483647  # the guard's own channel to the model: not a host's
    n = len(fmu.log)
    assert (
        i.f.fmi3SetFloat64(i.c, vrs, 1, (c_double * 1)(0.0), 1) == ERROR
        and "value reference 2147483647 is unknown" in fmu.log[n][1]
    )
    assert i.f.fmi3SetFloat64(i.c, vrs, 1, (c_double * 3)(0.0, 1.0, 1e-3), 3) == ERROR  # as the guard sends it
    ints = (c_int32 * 1)()
    vrs[0] = i.vr("w1")
    n = len(fmu.log)
    assert i.f.fmi3GetInt32(i.c, vrs, 1, ints, 1) == ERROR and "is of type Float64" in fmu.log[n][1]
    vrs2 = (c_uint * 2)(i.vr("w1"), i.vr("w2"))
    n = len(fmu.log)
    assert i.f.fmi3GetFloat64(i.c, vrs2, 2, (c_double * 3)(), 3) == ERROR  # nValues != 2
    assert i.set_float64(u=0.5) == OK  # an input: any time
    i.free()
    i = drive3(fmu, "instantiated", {})
    n = len(fmu.log)
    assert i.set_int32(model_form=7) == ERROR and "model_form = 7 is outside [0, 1]" in fmu.log[n][1]
    i.free()


def test_a_failed_step_is_a_discard_in_step_mode_and_the_state_stays(raw3):
    """FMI 3.0 (2.2.3): after fmi3Discard the FMU is where it was before the call, in Step Mode."""
    fmu = raw3["Reactor"]
    i = drive3(fmu, "step mode", {})
    before = i.get_float64("w1", "w2")[1]
    assert i.set_float64(u=math.inf) == OK
    status, event, terminate, early, last = i.do_step(0.0, 0.1)
    assert (status, event, terminate, early, last) == (DISCARD, False, False, False, 0.0), fmu.log[-2:]
    assert "u = inf is not finite" in fmu.log[-1][1]
    assert i.get_float64("w1", "w2")[1] == before
    assert i.set_float64(u=0.5) == OK and i.do_step(0.0, 0.1)[:5] == (OK, False, False, False, 0.1)
    i.free()


def test_the_hosts_tolerance_reaches_the_reactor_as_in_fmi2(raw3, fmus):
    """pythonfmu3 drops the arguments of fmi3EnterInitializationMode; the guard hands them to the
    model: a tighter tolerance than rtol wins (as with fmi2SetupExperiment), a looser one does not."""
    from support.fmi_helpers import open_slave

    fmu = raw3["Reactor"]
    got = {}
    for tol in (None, 1e-4, 1e-13):
        i = fmu.instance()
        assert i.set(Da1=3.0, Da2=2.0) == OK and i.enter_init(tolerance=tol) == OK and i.exit_init() == OK
        assert i.set_float64(u=0.8) == OK and i.do_step(0.0, 0.5)[0] == OK
        got[tol] = i.get_float64("w1", "w2")[1]
        i.free()
        with open_slave(fmus["Reactor"]) as s:  # the FMI 2.0 Reactor, the same experiment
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


def test_the_fmi2_and_fmi3_states_of_a_model_are_not_interchangeable(raw3, fmus):
    from support.fmi_helpers import open_slave

    r = drive3(raw3["Reactor"], "step mode", {})
    with open_slave(fmus["Reactor"]) as s:
        s.init()
        two = bytes(s.fmu.serializeFMUstate(s.fmu.getFMUstate()))
    n = len(raw3["Reactor"].log)
    status, _ = r.deserialize(two)
    assert status == ERROR and "not a serialized state" in raw3["Reactor"].log[n][1]
    r.free()


def _run_c_host(host, unzip, token, vrs, steps=50, h=0.02, valgrind=False, env=None):
    argv = [
        str(host),
        str(unzip / "binaries" / "x86_64-linux" / "Reactor.so"),
        token,
        str(unzip / "resources") + "/",
        str(steps),
        str(h),
        str(vrs["u"]),
        "0.6",
        str(vrs["w1"]),
        str(vrs["w2"]),
    ]
    if valgrind:
        argv = ["valgrind", "-q", "--error-exitcode=0"] + argv
    return subprocess.run(argv, env=env or {}, capture_output=True, text=True, timeout=600)


def test_a_c_host_without_libpython_gets_the_fmi2_numbers(raw3, fmus3, fmus, c_host3, tmp_path):
    """env -i: no LD_PRELOAD, no PYTHONHOME; the guard loads a libpython itself. The rows are
    the FMI 2.0 Reactor's in fmpy, bit for bit (the C host prints 17 digits)."""
    from support.fmi_helpers import open_slave

    fmu = raw3["Reactor"]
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


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")
def test_the_exit_path_is_clean_in_a_c_host_under_valgrind(raw3, fmus3, c_host3, tmp_path):
    from support.c_hosts import memory_errors as _memory_errors

    fmu = raw3["Reactor"]
    vrs = {k: v[0] for k, v in fmu.vars.items()}
    unzip = _unzip(fmus3["Reactor"], tmp_path / "R")
    for env in ({"PYTHONMALLOC": "malloc"}, {"PYTHONMALLOC": "malloc", "FMU3_HOST_FINALIZE": "1"}):
        done = _run_c_host(c_host3, unzip, fmu.token, vrs, steps=3, valgrind=True, env=env)
        assert done.returncode == 0 and len(done.stdout.splitlines()) == 3, done.stderr[-2000:]
        assert _memory_errors(done.stderr) == [], (env, _memory_errors(done.stderr)[:2])
