"""The FMI 3.0 guard (build_scripts/cstr_cosim/fmu_build/guard/fmi3_guard.c, the committed fmi3_guard_linux64.so) in
front of pythonfmu3 0.3.4, on a fixture model (tests/fixtures/guard3_fixture_slave.py) built
here with pythonfmu3 and laid out as the project's FMI 3.0 FMUs are: the guard as
binaries/x86_64-linux/<id>.so, pythonfmu3's binary as <id>.pythonfmu.so, resources/fmi_guard.txt
written from the modelDescription with the build's set_rule.

Oracles: the FMI 3.0 standard's co-simulation state machine (section 4.2.1 and the common
states of 2.3; the table is in fmi3_guard.c), the status codes of 2.2.3, the model's own
arithmetic (y = gain * u * time after a step) and valgrind's reports at exit."""

import ctypes
import math
import os
import shutil
import subprocess
import zipfile
from ctypes import byref, c_bool, c_double, c_size_t, c_uint, c_void_p
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

from support.guard3_harness import DISCARD, ERROR, FATAL, OK, Fmu

pythonfmu3 = pytest.importorskip("pythonfmu3")

ROOT = Path(__file__).resolve().parents[2]
GUARD3 = ROOT / "build_scripts" / "cstr_cosim" / "fmu_build" / "guard" / "fmi3_guard_linux64.so"
MODEL = ROOT / "tests" / "fixtures" / "guard3_fixture_slave.py"
HOST_SRC = ROOT / "tests" / "c_host" / "fmu3_host.c"
RANGES = {"order": ("0", "5")}  # pythonfmu3 0.3.4 writes no min/max; our build does (fmi3_model)


def guard_table(md_xml):
    """fmi_guard.txt as the build writes it for FMI 3.0 (build.guard_rules), after adding the
    ranges our build writes into modelDescription.xml."""
    from cstr_cosim.fmu_build.build import guard_rules

    root = ET.fromstring(md_xml)
    for sv in root.find("ModelVariables"):
        if sv.get("name") in RANGES:
            sv.set("min", RANGES[sv.get("name")][0])
            sv.set("max", RANGES[sv.get("name")][1])
    return guard_rules(ET.tostring(root), fmi=3)


def guarded(raw, out, token=None):
    """The pythonfmu3 FMU `raw` rewritten into the project's FMI 3.0 layout (another
    instantiationToken if given)."""
    with zipfile.ZipFile(raw) as z, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as o:
        md = z.read("modelDescription.xml")
        root = ET.fromstring(md)
        mid = root.find("CoSimulation").get("modelIdentifier")
        if token:
            md = md.replace(root.get("instantiationToken").encode(), token.encode())
        for info in z.infolist():
            data = md if info.filename == "modelDescription.xml" else z.read(info.filename)
            if info.filename == f"binaries/x86_64-linux/{mid}.so":
                o.writestr(f"binaries/x86_64-linux/{mid}.pythonfmu.so", data)
                o.writestr(f"binaries/x86_64-linux/{mid}.so", GUARD3.read_bytes())
            else:
                o.writestr(info, data)
        o.writestr("resources/fmi_guard.txt", guard_table(md))
    return out


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("guard3")
    raw = Path(
        pythonfmu3.FmuBuilder.build_FMU(MODEL, tmp / "raw", canGetAndSetFMUState=True, canSerializeFMUState=True)
    )
    return {
        "raw": raw,
        "ours": guarded(raw, tmp / "Guard3.fmu"),
        "other": guarded(raw, tmp / "Other.fmu", token="00000000-0000-0000-0000-000000000000"),
    }


@pytest.fixture
def fmu(built):
    f = Fmu(built["ours"])
    yield f
    f.close()


def said(fmu, status, want, *words):
    msg = fmu.log[-1][1] if fmu.log else ""
    assert status == want, (status, want, fmu.log[-3:])
    for w in words:
        assert w in msg, (w, msg)


def stepping(fmu, **values):
    i = fmu.instance()
    assert i.set(**values) == OK, fmu.log[-2:]
    assert i.enter_init() == OK and i.exit_init() == OK, fmu.log[-2:]
    return i


def test_version_and_what_cannot_be_instantiated(fmu):
    f = fmu.lib
    assert f.fmi3GetVersion() == b"3.0"
    assert fmu.instantiate(event_mode=True) is None and "eventModeUsed = true" in fmu.log[-1][1]
    assert fmu.instantiate(token="nope") is None and "instantiationToken nope" in fmu.log[-1][1]
    assert fmu.instantiate(resources="/nowhere/") is None and "fmi_guard.txt" in fmu.log[-1][1]
    assert fmu.instantiate(name=" ") is None and "instanceName must be a non-empty string" in fmu.log[-1][1]
    assert not f.fmi3InstantiateModelExchange(
        b"m", fmu.token.encode(), fmu.resource_path().encode(), False, True, None, fmu._logger
    )
    assert "fmi3InstantiateModelExchange" in fmu.log[-1][1]
    assert not f.fmi3InstantiateScheduledExecution(
        b"s", fmu.token.encode(), fmu.resource_path().encode(), False, True, None, fmu._logger, None, None, None
    )
    assert "fmi3InstantiateScheduledExecution" in fmu.log[-1][1]
    fmu.instance(early_return=True).free()  # earlyReturnAllowed is harmless


def test_every_function_these_fmus_lack_is_an_error_naming_it(fmu):
    """pythonfmu3 throws outside any try for most of these (the host aborts)."""
    i, f = fmu.instance(), fmu.lib
    vr, buf, n = (c_uint * 1)(1), (ctypes.c_char * 64)(), c_size_t()
    calls = {}
    for t in ("Float32", "Int8", "UInt8", "Int16", "UInt16", "UInt32"):
        calls[f"fmi3Get{t}"] = lambda t=t: getattr(f, f"fmi3Get{t}")(i.c, vr, 1, buf, 1)
        calls[f"fmi3Set{t}"] = lambda t=t: getattr(f, f"fmi3Set{t}")(i.c, vr, 1, buf, 1)
    calls.update(
        {
            "fmi3GetBinary": lambda: f.fmi3GetBinary(i.c, vr, 1, buf, buf, 1),
            "fmi3SetBinary": lambda: f.fmi3SetBinary(i.c, vr, 1, buf, buf, 1),
            "fmi3GetClock": lambda: f.fmi3GetClock(i.c, vr, 1, buf),
            "fmi3SetClock": lambda: f.fmi3SetClock(i.c, vr, 1, buf),
            "fmi3GetNumberOfVariableDependencies": lambda: f.fmi3GetNumberOfVariableDependencies(i.c, 1, byref(n)),
            "fmi3GetVariableDependencies": lambda: f.fmi3GetVariableDependencies(i.c, 1, buf, buf, buf, buf, 0),
            "fmi3GetIntervalDecimal": lambda: f.fmi3GetIntervalDecimal(i.c, vr, 1, buf, buf),
            "fmi3GetIntervalFraction": lambda: f.fmi3GetIntervalFraction(i.c, vr, 1, buf, buf, buf),
            "fmi3GetShiftDecimal": lambda: f.fmi3GetShiftDecimal(i.c, vr, 1, buf),
            "fmi3GetShiftFraction": lambda: f.fmi3GetShiftFraction(i.c, vr, 1, buf, buf),
            "fmi3SetIntervalDecimal": lambda: f.fmi3SetIntervalDecimal(i.c, vr, 1, buf),
            "fmi3SetIntervalFraction": lambda: f.fmi3SetIntervalFraction(i.c, vr, 1, buf, buf),
            "fmi3SetShiftDecimal": lambda: f.fmi3SetShiftDecimal(i.c, vr, 1, buf),
            "fmi3SetShiftFraction": lambda: f.fmi3SetShiftFraction(i.c, vr, 1, buf, buf),
            "fmi3EvaluateDiscreteStates": lambda: f.fmi3EvaluateDiscreteStates(i.c),
            "fmi3ActivateModelPartition": lambda: f.fmi3ActivateModelPartition(i.c, 1, 0.0),
            "fmi3UpdateDiscreteStates": lambda: f.fmi3UpdateDiscreteStates(i.c, buf, buf, buf, buf, buf, buf),
            "fmi3EnterEventMode": lambda: f.fmi3EnterEventMode(i.c),
            "fmi3EnterStepMode": lambda: f.fmi3EnterStepMode(i.c),
            "fmi3EnterConfigurationMode": lambda: f.fmi3EnterConfigurationMode(i.c),
            "fmi3ExitConfigurationMode": lambda: f.fmi3ExitConfigurationMode(i.c),
            "fmi3EnterContinuousTimeMode": lambda: f.fmi3EnterContinuousTimeMode(i.c),
            "fmi3CompletedIntegratorStep": lambda: f.fmi3CompletedIntegratorStep(i.c, True, buf, buf),
            "fmi3SetTime": lambda: f.fmi3SetTime(i.c, 1.0),
            "fmi3SetContinuousStates": lambda: f.fmi3SetContinuousStates(i.c, buf, 0),
            "fmi3GetContinuousStateDerivatives": lambda: f.fmi3GetContinuousStateDerivatives(i.c, buf, 0),
            "fmi3GetEventIndicators": lambda: f.fmi3GetEventIndicators(i.c, buf, 0),
            "fmi3GetContinuousStates": lambda: f.fmi3GetContinuousStates(i.c, buf, 0),
            "fmi3GetNominalsOfContinuousStates": lambda: f.fmi3GetNominalsOfContinuousStates(i.c, buf, 0),
            "fmi3GetNumberOfEventIndicators": lambda: f.fmi3GetNumberOfEventIndicators(i.c, byref(n)),
            "fmi3GetNumberOfContinuousStates": lambda: f.fmi3GetNumberOfContinuousStates(i.c, byref(n)),
            "fmi3GetDirectionalDerivative": lambda: f.fmi3GetDirectionalDerivative(i.c, vr, 1, vr, 1, buf, 1, buf, 1),
            "fmi3GetAdjointDerivative": lambda: f.fmi3GetAdjointDerivative(i.c, vr, 1, vr, 1, buf, 1, buf, 1),
            "fmi3GetOutputDerivatives": lambda: f.fmi3GetOutputDerivatives(i.c, vr, 1, buf, buf, 1),
        }
    )
    for name, call in calls.items():
        before = len(fmu.log)
        assert call() == ERROR, name
        assert len(fmu.log) == before + 1 and fmu.log[-1][1].startswith(name), (name, fmu.log[-2:])
    assert i.set(gain=3.0) == OK  # the instance is unharmed
    i.free()


def test_calls_out_of_order_are_refused_by_name(fmu):
    i, f = fmu.instance(), fmu.lib
    said(fmu, i.exit_init(), ERROR, "fmi3ExitInitializationMode is not allowed in state Instantiated")
    said(fmu, i.do_step(0, 1)[0], ERROR, "fmi3DoStep is not allowed in state Instantiated")
    said(fmu, f.fmi3Terminate(i.c), ERROR, "fmi3Terminate is not allowed in state Instantiated")
    said(fmu, i.enter_init(), OK)
    said(fmu, i.enter_init(), ERROR, "fmi3EnterInitializationMode is not allowed in state Initialization Mode")
    said(fmu, f.fmi3Terminate(i.c), ERROR, "fmi3Terminate is not allowed in state Initialization Mode")
    said(fmu, i.exit_init(), OK)
    said(fmu, f.fmi3EnterStepMode(i.c), ERROR, "fmi3EnterStepMode is not allowed in state Step Mode")
    said(fmu, f.fmi3Terminate(i.c), OK)
    said(fmu, i.do_step(0, 1)[0], ERROR, "fmi3DoStep is not allowed in state Terminated")
    said(fmu, i.set(u=1.0), ERROR, "fmi3SetFloat64 is not allowed in state Terminated")
    said(fmu, i.get_float64("y")[0], OK)
    said(fmu, f.fmi3Reset(i.c), OK)
    said(fmu, i.enter_init(), OK)  # back to Instantiated
    i.free()


def test_the_rules_table_types_ranges_and_value_counts(fmu):
    i, f = fmu.instance(), fmu.lib
    said(fmu, i.set(y=1.0), ERROR, "value reference 4 (y) is an output or calculated value")
    said(fmu, i.set(time=1.0), ERROR, "(time) is an output or calculated value")
    said(fmu, i.set(order=7), ERROR, "order = 7 is outside [0, 5]")
    said(fmu, i.set_float64(order=1.0), ERROR, "(order) is of type Int32")
    said(
        fmu, f.fmi3GetFloat64(i.c, (c_uint * 1)(1), 1, (c_double * 3)(), 3), ERROR, "nValues = 3 for 1 value references"
    )
    # the experiment channel's value reference is no host's
    said(
        fmu,
        f.fmi3SetFloat64(i.c, (c_uint * 1)(2147483647), 1, (c_double * 1)(0), 1),
        ERROR,
        "value reference 2147483647 is unknown",
    )
    assert i.get_float64("gain", "u") == (OK, [2.0, 1.0])  # start values in Instantiated
    said(fmu, i.set(gain=3.0, order=2), OK)
    said(fmu, i.enter_init(), OK)
    said(fmu, i.exit_init(), OK)
    said(fmu, i.set(gain=1.0), ERROR, "(gain) is a fixed parameter", "(state Step Mode)")
    said(fmu, i.set(u=2.0), OK)
    i.free()


def test_the_experiment_reaches_the_model_and_is_checked(fmu):
    i = fmu.instance()
    said(
        fmu,
        i.enter_init(start=1.0, stop=0.5),
        ERROR,
        "fmi3EnterInitializationMode: start 1, stop 0.5",
        "need a finite start, stop >= start, 0 < tolerance < 1",
    )
    said(fmu, i.enter_init(tolerance=2.0), ERROR, "tolerance 2")
    said(fmu, i.enter_init(start=math.inf), ERROR, "need a finite start")
    said(fmu, i.enter_init(start=1.5, stop=4.0, tolerance=1e-6), OK)
    assert i.get_float64("start_seen") == (OK, [1.5])
    i.free()


def test_do_step_sets_every_out_argument(fmu):
    i, f = stepping(fmu, gain=3.0, u=2.0), fmu.lib
    assert i.do_step(0.0, 0.5) == (OK, False, False, False, 0.5)
    assert i.get_float64("y") == (OK, [3.0 * 2.0 * 0.5])
    said(fmu, i.do_step(0.5, 0.0)[0], ERROR, "step size > 0")
    ev = c_bool()
    said(fmu, f.fmi3DoStep(i.c, 0.5, 0.5, True, byref(ev), None, byref(ev), None), ERROR, "NULL out-argument")
    assert i.set(u=200.0) == OK  # the model logs an error: discard
    assert i.do_step(0.5, 0.5) == (DISCARD, False, False, False, 0.5)
    assert i.set(u=-200.0) == OK  # do_step returns False
    assert i.do_step(0.5, 0.5) == (DISCARD, False, False, False, 0.5)
    assert i.set(u=1.0) == OK
    assert i.do_step(0.5, 0.5)[0] == OK  # still Step Mode after fmi3Discard
    assert i.set(u=math.nan) == OK and i.do_step(1.0, 0.5)[0] == OK
    said(fmu, i.get_float64("y")[0], ERROR, "fmi3GetFloat64: y is NaN")
    i.free()


def test_an_error_logged_at_exit_initialization_mode_is_an_error(fmu):
    i = fmu.instance()
    assert i.set(order=4) == OK and i.enter_init() == OK
    said(fmu, i.exit_init(), ERROR, "bad parameter: order 4")
    said(
        fmu,
        i.do_step(0, 0.5)[0],
        ERROR,
        "fmi3DoStep is not allowed in state Terminated (after fmi3Error)",
        "the error was: bad parameter",
    )
    said(fmu, i.get_float64("y")[0], OK)
    said(fmu, fmu.lib.fmi3Reset(i.c), OK)
    assert i.get_int32("order") == (OK, [1])
    i.free()


def test_after_fatal_nothing_reaches_pythonfmu3(fmu):
    i, f = stepping(fmu, u=42.0), fmu.lib  # do_step raises: fmi3Fatal
    assert i.do_step(0, 0.5)[0] == FATAL
    for status in (
        i.get_float64("y")[0],
        i.set(u=1.0),
        f.fmi3Reset(i.c),
        i.get_state()[0],
        f.fmi3Terminate(i.c),
        f.fmi3SetDebugLogging(i.c, True, 0, None),
    ):
        assert status == ERROR and "not allowed after fmi3Fatal (Fatal py exception" in fmu.log[-1][1], fmu.log[-1]
    i.free()


def test_states_round_trip_and_foreign_ones_are_refused(fmu, built):
    i, f = stepping(fmu, gain=3.0, u=2.0), fmu.lib
    assert i.do_step(0.0, 0.5)[0] == OK
    status, state = i.get_state()
    assert status == OK
    data = i.serialize(state)
    assert data[:8] == b"CSTRFMU3"
    assert i.do_step(0.5, 0.5)[0] == OK and i.get_float64("y")[1] == [6.0]
    status, copy = i.deserialize(data)
    assert status == OK
    said(fmu, f.fmi3SetFMUState(i.c, copy), OK)
    assert i.get_float64("y")[1] == [3.0]
    said(fmu, i.deserialize(b"garbage" * 20)[0], ERROR, "are not a serialized state of this project's FMUs")
    said(fmu, i.deserialize(data[:-3])[0], ERROR, "truncated or padded")
    bad = bytearray(data)
    bad[-1] ^= 0xFF
    said(fmu, i.deserialize(bytes(bad))[0], ERROR, "CRC-32 mismatch")
    said(fmu, f.fmi3SetFMUState(i.c, c_void_p(0x1234)), ERROR, "is not a live FMU state of this FMU")
    other = Fmu(built["other"])
    j = other.instance()
    said(other, j.deserialize(data)[0], ERROR, "the state belongs to another FMU")
    said(other, other.lib.fmi3SetFMUState(j.c, state), ERROR, "is not a live FMU state")
    j.free()
    other.close()
    assert f.fmi3FreeFMUState(i.c, byref(state)) == OK and f.fmi3FreeFMUState(i.c, byref(copy)) == OK
    i.free()


def test_the_resources_folder_leaves_sys_path_with_the_last_instance(fmu):
    import sys

    i, j = fmu.instance("a"), fmu.instance("b")
    res = str(fmu.dir / "resources")
    assert any(p.rstrip("/") == res for p in sys.path)
    i.free()
    assert any(p.rstrip("/") == res for p in sys.path)
    j.free()
    assert not any(p.rstrip("/") == res for p in sys.path)


def test_fmpy_simulates_and_validates_it(built):
    import fmpy
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(built["ours"])) == []
    res = fmpy.simulate_fmu(
        str(built["ours"]), start_time=0.0, stop_time=1.0, output_interval=0.5, start_values={"gain": 3.0}, output=["y"]
    )
    assert [tuple(r) for r in res] == [(0.0, 3.0), (0.5, 1.5), (1.0, 3.0)]


@pytest.fixture(scope="module")
def c_host(built, tmp_path_factory):
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    tmp = tmp_path_factory.mktemp("c_host3")
    exe = tmp / "fmu3_host"
    subprocess.run([cc, "-O2", "-o", str(exe), str(HOST_SRC), "-ldl"], check=True)
    with zipfile.ZipFile(built["ours"]) as z:
        z.extractall(tmp / "fmu")
    root = ET.parse(tmp / "fmu" / "modelDescription.xml").getroot()
    lib = tmp / "fmu" / "binaries" / "x86_64-linux" / f"{root.find('CoSimulation').get('modelIdentifier')}.so"
    return [str(exe), str(lib), root.get("instantiationToken"), str(tmp / "fmu" / "resources") + "/"]


def test_a_c_host_without_libpython_under_env_i(c_host):
    proc = subprocess.run(
        ["env", "-i"] + c_host + ["4", "0.25", "3", "2.0", "4"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = [[float(x) for x in line.split()] for line in proc.stdout.splitlines()]
    assert rows == [[4.0 * t, t] for t in (0.25, 0.5, 0.75, 1.0)]


needs_valgrind = pytest.mark.skipif(shutil.which("valgrind") is None, reason="valgrind is not installed")


def valgrind_host(argv, env=()):
    return subprocess.run(
        ["env", "-i"]
        + list(env)
        + ["valgrind", "-q", "--error-exitcode=1", "--leak-check=no"]
        + argv
        + ["3", "0.25", "3", "2.0", "4"],
        capture_output=True,
        text=True,
        timeout=600,
    )


@pytest.mark.slow
@needs_valgrind
@pytest.mark.parametrize("how", ["never finalizes", "finalizes and unloads"])
def test_the_exit_path_is_clean_under_valgrind(c_host, how):
    proc = valgrind_host(c_host, ["FMU3_HOST_FINALIZE=1"] if how != "never finalizes" else [])
    assert proc.returncode == 0 and len(proc.stdout.splitlines()) == 3, proc.stderr[-3000:]
    assert "Invalid" not in proc.stderr, proc.stderr[-3000:]


@pytest.mark.slow
@needs_valgrind
def test_the_exit_check_can_fail(c_host):
    """pythonfmu3's bare binary in the same host (given a libpython) reads freed memory at exit:
    its static interpreter state, assigned again by its ELF destructor after its exit handler
    destroyed it."""
    from support.c_hosts import libpython

    exe, lib, token, resources = c_host
    bare = lib[: -len(".so")] + ".pythonfmu.so"
    proc = valgrind_host([exe, bare, token, resources], [f"LD_PRELOAD={libpython()}", "FMU3_HOST_ANY_OUT=1"])
    assert len(proc.stdout.splitlines()) == 3, proc.stderr[-3000:]
    assert proc.returncode == 1 and "finalizePythonInterpreter" in proc.stderr, proc.stderr[-3000:]
