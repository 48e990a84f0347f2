"""Where no guard is in front of pythonfmu's binary (win64; a host that loads
<id>.pythonfmu.so itself), every refusal is fmi2Fatal with the message logged, never fmi2OK;
the guarded linux64 FMU still gives fmi2Error. Tested on linux with pythonfmu's own binary:
copies of the FMUs whose binaries/linux64/<id>.so is pythonfmu's binary, without the guard,
opened through fmpy's FMU2Slave, each probe in a process of its own (tests/support/unguarded_probe.py).
Issue 22: the same for the FMI 3.0 set (pythonfmu3's binary as binaries/x86_64-linux/<id>.so;
fmi3Fatal without the guard, fmi3Error with it), but for the experiment: pythonfmu3 drops the
arguments of fmi3EnterInitializationMode, so without the guard nothing can check them (issue 18, item 7)."""

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parents[1] / "support"
ERROR, FATAL, DISCARD = 3, 4, 2

# probe -> (the message logged, status with the guard)
PROBES = {
    "bad_gain": ("must be gains with s^2 - k2*s - k1 Hurwitz", ERROR),
    "fixed_parameter_in_step_mode": (
        "(Da1) is a fixed parameter: settable only before the exit from initialization mode",
        ERROR,
    ),
    "set_an_output": ("(w1) is an output or calculated value: never set", ERROR),
    "integer_out_of_range": ("seed = -1 is outside [0, 2147483647]", ERROR),
    "real_out_of_range": ("duration = -1", ERROR),
    "bad_experiment": ("need a finite start, stop >= start, 0 < tolerance < 1", ERROR),
    "step_before_initialization": ("fmi2DoStep is not allowed in state instantiated", ERROR),
    "another_fmus_state": ("", ERROR),
    "another_fmus_serialized_state": ("", ERROR),
    "truncated_state": ("", ERROR),
    "incomplete_state": ("names missing ['w2']", ERROR),
    "crafted_state": ("setFMUstate refused: invalid Da1 = -1.0: must be a finite number > 0", ERROR),
    "nan_read": ("fmi2GetReal: u is NaN", ERROR),
}
# what the message says without the guard where the guard's own wording differs
UNGUARDED_TEXT = {
    "another_fmus_state": "setFMUstate refused: it belongs to the FMU with GUID",
    "another_fmus_serialized_state": "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU "
    "(a state of the FMU with GUID",
    "truncated_state": "fmi2DeSerializeFMUstate: the bytes are not a state of this FMU (JSONDecodeError",
}


BINARIES = {2: "linux64", 3: "x86_64-linux"}
# the FMI 3.0 names of the functions PROBES and UNGUARDED_TEXT name
FMI3_NAMES = {
    "fmi2DoStep": "fmi3DoStep",
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2DeSerializeFMUstate": "fmi3DeserializeFMUState",
}
NOT_WITHOUT_GUARD = {3: {"bad_experiment"}}  # pythonfmu3 never hands the experiment to Python


def text_for(fmi, text):
    for two, three in FMI3_NAMES.items() if fmi == 3 else ():
        text = text.replace(two, three)
    return text.lower()


def unguarded_copy(fmu, dest, fmi=2):
    """``fmu`` with pythonfmu's binary as binaries/<platform>/<id>.so and no guard."""
    ident = fmu.stem
    folder = BINARIES[fmi]
    guard, inner = f"binaries/{folder}/{ident}.so", f"binaries/{folder}/{ident}.pythonfmu.so"
    out = dest / fmu.name
    with zipfile.ZipFile(fmu) as zi, zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as zo:
        names = zi.namelist()
        assert guard in names and inner in names
        for name in names:
            if name != guard:
                zo.writestr(guard if name == inner else name, zi.read(name))
    return out


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def variants(request, tmp_path_factory):
    fmi = request.param
    fmus = request.getfixturevalue("fmus3" if fmi == 3 else "fmus")
    unguarded = tmp_path_factory.mktemp(f"unguarded{fmi}")
    for path in fmus.values():
        unguarded_copy(Path(path), unguarded, fmi)
    return {"guarded": Path(fmus["Reactor"]).parent, "unguarded": unguarded, "fmi": fmi}


def run_probe(probe, folder, library=None):
    cmd = [sys.executable, str(HERE / "unguarded_probe.py"), probe, str(folder)]
    if library:
        cmd += ["--library", library]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.splitlines()[-1])


def logged(out, status):
    return [m for s, c, m in out["log"] if s == status and (status != ERROR or c == "logStatusError")]


@pytest.mark.slow
@pytest.mark.parametrize("probe", PROBES)
def test_unguarded_refusal_is_fatal_with_the_message_logged(variants, probe):
    fmi = variants["fmi"]
    out = run_probe(probe, variants["unguarded"])
    if probe in NOT_WITHOUT_GUARD.get(fmi, ()):
        assert out["status"] == 0, out  # not applied, and nothing can tell
        return
    text = text_for(fmi, UNGUARDED_TEXT.get(probe, PROBES[probe][0]))
    assert out["status"] == FATAL, out
    fatal = logged(out, FATAL)
    assert any("Fatal py exception" in m for m in fatal), out["log"]
    # the reason is the logStatusError message before pythonfmu's fatal line (whose own text
    # loses the exception when a message was logged: "unknown error"); bytes refused by
    # fmi2DeSerializeFMUstate (no instance to log with) are named in the fatal line itself
    where = fatal if probe.endswith(("serialized_state", "truncated_state")) else logged(out, ERROR)
    assert any(text in m.lower() for m in where), out["log"]


@pytest.mark.slow
@pytest.mark.parametrize("probe", PROBES)
def test_guarded_refusal_is_still_fmi2error(variants, probe):
    out = run_probe(probe, variants["guarded"])
    text, status = PROBES[probe]
    text = text_for(variants["fmi"], text)
    assert out["status"] == status, out
    assert any(text in m.lower() for m in logged(out, ERROR)), out["log"]
    assert not logged(out, FATAL), out["log"]


def test_pythonfmus_binary_loaded_directly_from_the_shipped_fmu_is_unguarded(variants):
    """A linux64 host that loads <id>.pythonfmu.so itself has no guard in front either."""
    out = run_probe("bad_gain", variants["guarded"], f"binaries/{BINARIES[variants['fmi']]}/{{id}}.pythonfmu.so")
    assert out["status"] == FATAL, out


@pytest.mark.slow
def test_unguarded_good_run_is_exactly_the_guarded_one(variants):
    guarded, unguarded = (run_probe("run", variants[v]) for v in ("guarded", "unguarded"))
    assert guarded["status"] == unguarded["status"] == 0, (guarded, unguarded)
    assert unguarded["result"] == guarded["result"]
    assert unguarded["result"]["discard"] == DISCARD  # a blow-up stays fmi2Discard
    assert not logged(unguarded, FATAL)


@pytest.mark.slow
def test_a_state_restarts_a_fresh_instance_with_and_without_the_guard(variants):
    """Issue 27, item 1: a serialized state set right after instantiation continues exactly as
    the instance it was taken from, on both paths."""
    for v in ("guarded", "unguarded"):
        out = run_probe("restart_from_a_state", variants[v])
        assert out["status"] == 0, out
        assert out["result"]["restored"] == out["result"]["continued"], out
