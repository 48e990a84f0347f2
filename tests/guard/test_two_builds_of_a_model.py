"""Two builds of one model (the same module names, different GUIDs or
instantiation tokens) in one process each run their own code, on both FMI versions.

The second build is the first's archive with one bundled source file patched and a new GUID
(modelDescription.xml and the guard's resources/fmi_guard.txt), which is what a build of the
patched source gives but for the GUID's value. Each process is a fresh fmpy host (a subprocess)
holding both instances at once, as a master with two components does. Measured on the guard
before this fix: both instances ran the first-instantiated build's code (w1 = 0.1, 0.1 and
0.5, 0.5), on FMI 3.0 and on FMI 2.0 alike; a build loaded after the other was freed was right (issue 27 (3))."""

import json
import subprocess
import sys
import uuid
import zipfile
from xml.etree import ElementTree as ET

import pytest

# instantiates every FMU given (in that order), then initializes them in the order given by
# the first argument (indices), and prints per FMU: initialized or the exception, and w1
HOST = r"""
import json, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from fmpy.fmi3 import FMU3Slave
order = [int(i) for i in sys.argv[1].split(",")]
fmus = []
for n, path in enumerate(sys.argv[2:]):
    md = read_model_description(path)
    three = md.fmiVersion.startswith("3")
    f = (FMU3Slave if three else FMU2Slave)(guid=md.guid, unzipDirectory=extract(path), instanceName=f"i{n}",
                                            modelIdentifier=md.coSimulation.modelIdentifier)
    f.instantiate(loggingOn=True)     # FMI 2.0: pythonfmu drops a model's errors when logging is off
    fmus.append((f, three, {v.name: v.valueReference for v in md.modelVariables}))
out = {}
for n in order:
    f, three, vr = fmus[n]
    try:
        if not three:
            f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        done = "initialized"
    except Exception as exc:
        done = f"refused: {exc}"
    w1 = (f.getFloat64 if three else f.getReal)([vr["w1"]])[0] if "w1" in vr and done == "initialized" else None
    out[n] = [done, w1]
for n, (f, three, vr) in enumerate(fmus):
    if out.get(n, [""])[0] == "initialized":
        f.terminate()
    f.freeInstance()
print(json.dumps(out))
"""


def patched_build(fmu, dest, suffix, old, new):
    """`fmu` with the bundled file ending in `suffix` patched (`old` -> `new`) and a new GUID."""
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i) for i in z.infolist()}
    root = ET.fromstring(entries["modelDescription.xml"])
    guid = root.get("instantiationToken") or root.get("guid")
    fresh = "{" + str(uuid.uuid5(uuid.UUID(guid.strip("{}")), "patched")) + "}"
    for name in ("modelDescription.xml", "resources/fmi_guard.txt"):
        entries[name] = entries[name].replace(guid.encode(), fresh.encode())
    (name,) = [n for n in entries if n.endswith(suffix)]
    assert entries[name].count(old) == 1, name
    entries[name] = entries[name].replace(old, new)
    with zipfile.ZipFile(dest, "w") as z:
        for name, data in entries.items():
            z.writestr(name, data)
    return dest


def host(order, *fmus):
    proc = subprocess.run(
        [sys.executable, "-c", HOST, ",".join(map(str, order)), *map(str, fmus)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return {int(k): v for k, v in json.loads(proc.stdout.splitlines()[-1]).items()}


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def built(request):
    return request.getfixturevalue("fmus3" if request.param == 3 else "fmus")


@pytest.mark.slow
def test_two_builds_of_the_reactor_each_run_their_own_code(built, tmp_path):
    """The second build's w1_0 defaults to 0.5 (the first's to 0.1): w1 after initialization
    shows which code each instance runs, whichever is instantiated first."""
    first = built["Reactor"]
    second = patched_build(
        first,
        tmp_path / "Reactor.fmu",
        "/reactor_model.py",
        b'self.parameter("w1_0", 0.1,',
        b'self.parameter("w1_0", 0.5,',
    )
    assert host([0, 1], first, second) == {0: ["initialized", 0.1], 1: ["initialized", 0.5]}
    assert host([0, 1], second, first) == {0: ["initialized", 0.5], 1: ["initialized", 0.1]}


@pytest.mark.slow
def test_a_module_imported_at_run_time_is_the_callers_build(built, tmp_path):
    """The Controller imports cstr_sfl.stability when it is initialized (a function-level import),
    after both builds are instantiated: the second build's stability refuses every gain. Each
    build must get its own module at that import, whichever was instantiated last."""
    first = built["Controller"]
    second = patched_build(
        first,
        tmp_path / "Controller.fmu",
        "/cstr_sfl/stability.py",
        b'    """Raise :class:`GainError` naming the gains and the poles unless the loop is Hurwitz."""\n',
        b'    """Refuses every gain (a patched build)."""\n'
        b'    raise ValueError("the patched build refuses every gain")\n',
    )
    for order in ([0, 1], [1, 0]):
        got = host(order, first, second)
        assert got[0][0] == "initialized", got
        assert got[1][0].startswith("refused"), got
