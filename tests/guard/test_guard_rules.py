"""The FMUs keep the FMI 2.0 rules to the letter (the guard in front of pythonfmu's
binary): every co-simulation function in every state, variability and causality, types,
configuration errors, FMU states (fuzzed), no Python exception into the host, and a clean
exit path. The FMU-state tests run on the FMI 3.0 set too (issue 22; its other strictness
tests: tests/guard/test_guard_rules_fmi3.py) (issue 12)."""
import json
import math
import os
import shutil
import subprocess
import sys
import zipfile
from ctypes import byref, c_double, c_int, c_uint, c_void_p
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

import cosim
from cosim import Component, Connection, System
from support.guard_api import PROBES, VERSIONS
from support.guard_harness import Fmu
from support.state_envelope import envelope, payload as payload_of

ROOT = Path(__file__).resolve().parents[2]
GUARD_DIR = ROOT / "build_scripts" / "cstr_cosim" / "fmu_build" / "guard"

STATES = ("instantiated", "initialization mode", "step mode (stepComplete)", "terminated", "error")


@pytest.fixture(scope="module")
def raw(fmus):
    opened = {name: Fmu(fmus[name]) for name in PROBES}
    yield opened
    for f in opened.values():
        f.close()


def drive(fmu, state, bad):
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


def probes(fmu, out, inp):
    """(function name, call, states where the standard allows it)."""
    real = c_double()
    flag = c_int()
    return [
        ("fmi2SetDebugLogging", lambda i: i.f.fmi2SetDebugLogging(i.c, 1, 0, None), set(STATES)),
        ("fmi2SetupExperiment", lambda i: i.setup(), {"instantiated"}),
        ("fmi2EnterInitializationMode", lambda i: i.f.fmi2EnterInitializationMode(i.c), {"instantiated"}),
        ("fmi2ExitInitializationMode", lambda i: i.f.fmi2ExitInitializationMode(i.c), {"initialization mode"}),
        ("fmi2DoStep", lambda i: i.f.fmi2DoStep(i.c, 0.0, 0.01, 1), {"step mode (stepComplete)"}),
        ("fmi2Terminate", lambda i: i.f.fmi2Terminate(i.c), {"step mode (stepComplete)"}),
        ("fmi2GetReal", lambda i: i.get_real(out)[0], {"initialization mode", "step mode (stepComplete)",
                                                      "terminated", "error"}),
        ("fmi2SetReal", lambda i: i.set_real(**{inp: 0.25}), {"instantiated", "initialization mode",
                                                               "step mode (stepComplete)"}),
        ("fmi2GetFMUstate", lambda i: i.get_state()[0], set(STATES)),
        ("fmi2GetRealStatus", lambda i: i.f.fmi2GetRealStatus(i.c, 2, byref(real)),
         {"step mode (stepComplete)", "terminated"}),
        ("fmi2GetBooleanStatus", lambda i: i.f.fmi2GetBooleanStatus(i.c, 3, byref(flag)),
         {"step mode (stepComplete)", "terminated"}),
        ("fmi2CancelStep", lambda i: i.f.fmi2CancelStep(i.c), set()),
        ("fmi2GetInteger", lambda i: i.f.fmi2GetInteger(i.c, None, 0, None), GETS),
        ("fmi2GetBoolean", lambda i: i.f.fmi2GetBoolean(i.c, None, 0, None), GETS),
        ("fmi2GetString", lambda i: i.f.fmi2GetString(i.c, None, 0, None), GETS),
        ("fmi2SetInteger", lambda i: i.f.fmi2SetInteger(i.c, None, 0, None), SETS),
        ("fmi2SetBoolean", lambda i: i.f.fmi2SetBoolean(i.c, None, 0, None), SETS),
        ("fmi2SetString", lambda i: i.f.fmi2SetString(i.c, None, 0, None), SETS),
        ("fmi2GetStatus", lambda i: i.f.fmi2GetStatus(i.c, 0, byref(flag)), STATUS),
        ("fmi2GetIntegerStatus", lambda i: i.f.fmi2GetIntegerStatus(i.c, 0, byref(flag)), STATUS),
        ("fmi2SetRealInputDerivatives", lambda i: i.f.fmi2SetRealInputDerivatives(i.c, None, 0, None, None), set()),
        ("fmi2GetRealOutputDerivatives", lambda i: i.f.fmi2GetRealOutputDerivatives(i.c, None, 0, None, None), set()),
        ("fmi2GetDirectionalDerivative",
         lambda i: i.f.fmi2GetDirectionalDerivative(i.c, None, 0, None, 0, None, None), set()),
        ("fmi2SerializedFMUstateSize", _serialized_size, set(STATES)),
        ("fmi2Reset", lambda i: i.f.fmi2Reset(i.c), set(STATES)),
    ]


GETS = {"initialization mode", "step mode (stepComplete)", "terminated", "error"}
SETS = {"instantiated", "initialization mode", "step mode (stepComplete)"}
STATUS = {"step mode (stepComplete)", "terminated"}


def _serialized_size(i):
    status, s = i.get_state()
    if status != 0:
        return status
    from ctypes import c_size_t
    n = c_size_t()
    return i.f.fmi2SerializedFMUstateSize(i.c, s, byref(n))


@pytest.mark.parametrize("name", list(PROBES))
def test_every_function_in_every_state(raw, name):
    fmu = raw[name]
    out, inp, bad, _ = PROBES[name]
    fixed_param = fmu.vars[inp][2] == "parameter"
    for state in STATES:
        for fn, call, allowed in probes(fmu, out, inp):
            i = drive(fmu, state, bad)
            n = len(fmu.log)
            status = call(i)
            text = " | ".join(m for _, m in fmu.log[n:])
            refused_by_state = f"{fn} is not allowed in state {state}" in text or \
                (fn == "fmi2CancelStep" and "fmi2CancelStep is not allowed" in text) or \
                (not allowed and f"{fn} is not supported" in text)
            if fn == "fmi2SetReal" and fixed_param and state == "step mode (stepComplete)":
                assert status == 3 and "a fixed parameter" in text, (name, state, fn, text)
            elif state in allowed:
                assert not refused_by_state, (name, state, fn, text)
                assert status in (0, 2) or (state == "error" and status == 3), (name, state, fn, status, text)
            else:
                assert status == 3 and refused_by_state, (name, state, fn, status, text)
                m = len(fmu.log)                   # nothing changed: still the same state
                assert i.f.fmi2CancelStep(i.c) == 3 and state in fmu.log[m][1], (name, state, fn)
            i.free()


def test_variability_causality_and_types_are_enforced(raw):
    fmu = raw["Reactor"]
    i = drive(fmu, "step mode (stepComplete)", {})
    before = i.get_real("Da1")[1]
    n = len(fmu.log)
    assert i.set_real(Da1=5.0) == 3 and "Da1) is a fixed parameter" in fmu.log[n][1]
    assert i.get_real("Da1")[1] == before                                # unchanged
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
    assert i.set_real(u=0.5) == 0                                        # an input: any time
    i.free()
    i = drive(fmu, "instantiated", {})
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
        text = re.sub(r"(?m)^r 5 .*\n", "", table.read_text())             # no text for rule 5
        text = re.sub(r"(?m)^v (\d+) R 0 (\d+) (.*) Da1$", r"v \1 R 9 \2 \3 Da1", text)      # beyond
        text = re.sub(r"(?m)^v (\d+) R 0 (\d+) (.*) w1_0$", r"v \1 R 5 \2 \3 w1_0", text)   # no text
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


def test_seed_is_range_checked_where_declared(raw):
    fmu = raw["Sensor"]
    i = drive(fmu, "instantiated", {})
    n = len(fmu.log)
    assert i.set_integer(seed=-1) == 3 and "seed = -1 is outside [0, 2147483647]" in fmu.log[n][1]
    i.free()


@pytest.mark.parametrize("name", list(PROBES))
def test_configuration_errors_are_fmi2error_from_exit_initialization(raw, name):
    fmu = raw[name]
    out, inp, bad, words = PROBES[name]
    i = drive(fmu, "error", bad)
    text = " | ".join(m for s, m in fmu.log[-4:] if s >= 3)
    assert words in text, text
    i.free()


def test_unstable_gains_name_k1_and_never_read_as_nan(raw):
    fmu = raw["Controller"]
    i = drive(fmu, "error", {"k1": 2.0})
    status, value = i.get_real("u")
    assert status == 3                                 # never NaN with fmi2OK
    assert any("k1" in m and "Hurwitz" in m for _, m in fmu.log[-3:])
    i.free()


def test_the_master_names_the_component_function_and_reason(fmus):
    system = System([Component("reactor", fmus["Reactor"]), Component("controller", fmus["Controller"])],
                    [Connection("reactor.w1", "controller.w1"), Connection("reactor.w2", "controller.w2"),
                     Connection("controller.u", "reactor.u")], stop_time=1.0, step_size=0.1)
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, parameters={"controller.k1": 2.0})
    e = info.value
    assert e.component == "controller" and e.function.startswith("fmi2") and e.status == 3
    assert "k1" in str(e) and "Hurwitz" in str(e)


# -- FMU states (both versions: the FMI 3.0 set as the FMI 2.0 one, tests/support/guard_api.py) ---------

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
    assert api.set_state(r, c_void_p(0xdeadbeef)) == 3
    assert api.reals(r, "w1", "w2") == before
    # serialized bytes of the other FMU, garbage, truncated
    cbytes = c.serialize(cstate)
    for data, words in ((cbytes, "belongs to another FMU"), (b"garbage" * 20, "are not a serialized state"),
                        (r.serialize(r.get_state()[1])[:-3], "truncated")):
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
    assert api.step(r, 0.0, 0.01) == 0                  # no Python exception was left set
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
    mutated = bytearray(data[:len(data) - cut] if cut < len(data) else b"")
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
@given(changes=st.dictionaries(st.sampled_from(["w1", "w2", "Da1", "time", "__guid__", "__format__", "_h_next",
                                                "bogus", "_initialized"]),
                               st.one_of(st.none(), st.booleans(), st.integers(-5, 5), st.floats(allow_nan=False),
                                         st.text(max_size=5), st.lists(st.integers(), max_size=2)),
                               min_size=1, max_size=3))
def test_fuzzed_crafted_states_are_checked_completely(reactor_state, changes):
    api, fmu, i, data = reactor_state
    payload = json.loads(payload_of(data))
    crafted = dict(payload, **changes)
    status, s = i.deserialize(envelope(data, json.dumps(crafted).encode()))
    assert status == 0
    before = api.reals(i, "w1", "w2")
    status = api.set_state(i, s)
    known = set(payload)                    # "time" is a variable of the FMI 3.0 Reactor only
    initialized = changes.get("_initialized", True)
    valid = not (set(changes) - known) and all(
        (v == payload[k] and type(v) is type(payload[k])) if k in ("__guid__", "__format__")
        else _same(payload[k], v) and _allowed(k, v, initialized)
        for k, v in changes.items())
    if not valid:
        assert status == 3 and api.reals(i, "w1", "w2") == before, (changes, fmu.log[-2:])
    else:
        assert status == 0, (changes, fmu.log[-2:])
    api.free_state(i, s)
    _, original = i.deserialize(data)                  # put the original back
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


# -- host safety ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def c_hosts(tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    assert cc, "a C compiler is needed for the non-Python host tests"
    d = tmp_path_factory.mktemp("hosts")
    for src in ("fmu_host.c", "fmu_rules_host.c"):
        subprocess.run([cc, "-O2", "-o", str(d / src[:-2]), str(ROOT / "tests" / "c_host" / src), "-ldl", "-lpthread"],
                       check=True)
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
    env = {}                                  # as env -i: the FMU finds its libpython itself
    proc = subprocess.run([str(c_hosts / "fmu_rules_host"), str(unzip / "binaries" / "linux64" / "Reactor.so"),
                           raw_guid(unzip), (unzip / "resources").as_uri(), str(vr["Da1"]), str(vr["w1"]),
                           str(vr["u"])], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    got = dict(line.split(" = ") for line in proc.stdout.splitlines())
    assert got == {"doStep before init": "3", "getReal unknown vr": "3", "setReal Da1 after init": "3",
                   "setReal output": "3", "setReal u": "0", "doStep": "0", "deserialize garbage": "3",
                   "doStep after terminate": "3", "getReal after terminate": "0"}, proc.stdout


_INTERRUPTED_HOST = """
import sys, fmpy
from fmpy.fmi2 import FMU2Slave
md = fmpy.read_model_description(sys.argv[1])
fmu = FMU2Slave(guid=md.guid, unzipDirectory=fmpy.extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="r")
fmu.instantiate(); fmu.setupExperiment(startTime=0.0)
fmu.enterInitializationMode(); fmu.exitInitializationMode(); fmu.doStep(0.0, 0.01); fmu.terminate()
armed = [True]
def ctrl_c_in_the_cleanup(event, args):       # the guard's cleanup code is the one exec left
    if event == "exec" and armed[0]:
        armed[0] = False
        raise KeyboardInterrupt
sys.addaudithook(ctrl_c_in_the_cleanup)
try:
    fmu.freeInstance()
    for _ in range(10 ** 6):
        pass
except KeyboardInterrupt:
    print("interrupted", armed[0])
    sys.exit(130)
print("not interrupted", armed[0])
"""


def test_a_ctrl_c_in_the_guards_cleanup_reaches_the_host(fmus):
    """The guard runs Python code when the last instance is freed; a Ctrl-C that lands in it
    was printed as a traceback and lost (cstr-cosim run then ended with exit 0, about 1 in 10
    Ctrl-Cs at that moment). It reaches the host's main thread as KeyboardInterrupt."""
    proc = subprocess.run([sys.executable, "-c", _INTERRUPTED_HOST, str(fmus["Reactor"])],
                          capture_output=True, text=True, timeout=120)
    assert (proc.returncode, proc.stdout.strip()) == (130, "interrupted False"), (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr


def raw_guid(unzip):
    import xml.etree.ElementTree as ET
    return ET.parse(unzip / "modelDescription.xml").getroot().get("guid")


# The exit path (valgrind) and hosts without libpython: tests/hosts/test_c_host.py.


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
