"""No quiet refusal in a C host. Every NULL from fmi2Instantiate and
fmi3InstantiateCoSimulation says why through the logger the host gave, on both FMI versions:

- a libpython the FMUs cannot run on (tests/c_host/fake_libpython.c: the C API's names and
  Py_GetVersion = "3.7.17 ..."), named by $CSTR_FMU_LIBPYTHON, found where the guard looks
  next, or already in the process (LD_PRELOAD): refused, naming the library and its version;
- a resources URI with a malformed escape (`%zz`, `%0`) or `%00` (a NUL that would cut the
  path short), or a folder named with a literal `%20` (pythonfmu reads it as a space): refused,
  naming it; a valid escape (`%20`, `%72`) is decoded and works;
- a model whose instantiation fails in pythonfmu: NULL with the reason, and the host can exit.

Measured on main's guard (8eb3247) before this fix, both versions: the fake libpython was taken
(even beside the FMU's own) and the NULL said only "cannot load Reactor.pythonfmu.so: undefined
symbol: _Py_NoneStruct", naming neither the libpython nor its version; `%zz`, `%0`, `%5` and
`%00` ending the URI were accepted (the instance was made and stepped); a literal `%20` folder
gave SIGSEGV (FMI 2.0) or a host that never ended (FMI 3.0); a failed model instantiation gave
a NULL with nothing from the guard (FMI 2.0: nothing at all), and with no model class found the
FMI 3.0 host never ended.

The hosts are our C hosts (tests/c_host/fmu_host.c, fmu3_host.c) under `env -i`: their logger
prints every message to stderr as "[name status category] message" (FMI 2.0) or
"[status category] message" (FMI 3.0) (issue 27 (10))."""

import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from support.c_hosts import Unzipped

ROOT = Path(__file__).resolve().parents[2]
FAKE_SRC = ROOT / "tests" / "c_host" / "fake_libpython.c"
SONAMES = [f"libpython3.{m}.so.1.0" for m in range(9, 14)]  # the ones the guard tries (3.9-3.13)
WRONG = "CPython 3.7; the FMUs run on CPython 3.9-3.13"


@pytest.fixture(scope="module")
def fake_libpython(tmp_path_factory):
    """The fake as `fake_libpython.so`, and a folder holding it under every soname the guard tries
    (for LD_LIBRARY_PATH: then every libpython the guard can find is a CPython 3.7)."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    assert cc, "a C compiler is needed for the non-Python host tests"
    root = tmp_path_factory.mktemp("fake_libpython")
    so = root / "fake_libpython.so"
    subprocess.run([cc, "-shared", "-fPIC", "-O2", "-o", str(so), str(FAKE_SRC)], check=True)
    (root / "sonames").mkdir()
    for name in SONAMES:
        shutil.copy(so, root / "sonames" / name)
    return so, root / "sonames"


@pytest.fixture(params=[2, 3], ids=["fmi2", "fmi3"])
def reactor(request, tmp_path):
    """The Reactor FMU of that FMI version, unzipped: (version, Unzipped, host, library, resources)."""
    version = request.param
    built = request.getfixturevalue("fmus3" if version == 3 else "fmus")
    host = request.getfixturevalue("c_host3" if version == 3 else "fmu_host")
    fmu = Unzipped(built["Reactor"], tmp_path / "unzipped dir" / "Reactor")  # a space: %20 in its URI
    if version == 3:
        lib, resources = fmu.dir / "binaries" / "x86_64-linux" / "Reactor.so", str(fmu.dir / "resources") + "/"
    else:
        lib, resources = fmu.lib, fmu.resources
    return version, fmu, host, lib, resources


def run(reactor, resources=None, timeout=300, **env):
    """The C host under `env -i` plus `env`, 3 steps: (returncode, stdout rows, stderr)."""
    version, fmu, host, lib, default = reactor
    argv = [
        str(host),
        str(lib),
        fmu.guid,
        default if resources is None else resources,
        "3",
        "0.01",
        str(fmu.vr["u"]),
        "0.5",
        str(fmu.vr["w1"]),
    ]
    proc = subprocess.run(
        ["env", "-i", *(f"{k}={v}" for k, v in env.items()), *argv], capture_output=True, text=True, timeout=timeout
    )
    return proc.returncode, proc.stdout.splitlines(), proc.stderr


def instantiate(version):
    return "fmi3InstantiateCoSimulation" if version == 3 else "fmi2Instantiate"


def refused(version, rc, rows, err):
    """The host got NULL (it says "... failed" and exits 4) and its logger one error saying why:
    that message, without the logger's prefix."""
    assert rc == 4 and rows == [] and f"{instantiate(version)} failed" in err, err
    said = [line for line in err.splitlines() if f"] {instantiate(version)}: " in line]
    assert len(said) == 1, err
    assert re.match(r"\[(host )?3 logStatusError\] ", said[0]), said[0]  # fmi*Error
    return said[0].split("] ", 1)[1]


def no_libpython_but_fakes(fmu, sonames):
    """The FMU's record of the libpython it was built with names one that is not there, and every
    soname the guard tries next is the fake (LD_LIBRARY_PATH comes first in dlopen's search)."""
    rules = fmu.dir / "resources" / "fmi_guard.txt"
    text, n = re.subn(r"(?m)^libpython .*$", "libpython /nowhere/libpython3.99.so.1.0", rules.read_text())
    assert n == 1, text
    rules.write_text(text)
    return {"LD_LIBRARY_PATH": sonames}


# -- a libpython the FMUs cannot run on ------------------------------------------------------


def test_a_cstr_fmu_libpython_of_another_cpython_is_refused_by_name_and_version(reactor, fake_libpython):
    """$CSTR_FMU_LIBPYTHON is the fake and so is every other libpython the guard finds: NULL, and
    the message names each library tried with its version and says what to set."""
    version, fmu = reactor[:2]
    so, sonames = fake_libpython
    message = refused(version, *run(reactor, CSTR_FMU_LIBPYTHON=so, **no_libpython_but_fakes(fmu, sonames)))
    assert message.startswith(
        f"{instantiate(version)}: this process has no libpython and none could be loaded; "
        f"tried: {so} ({WRONG}); /nowhere/libpython3.99.so.1.0 ("
    ), message
    for name in SONAMES:
        assert f"; {name} ({WRONG})" in message, message
    assert message.endswith(
        "Set CSTR_FMU_LIBPYTHON to the path of a shared libpython of CPython 3.9-3.13 "
        "(e.g. `python3 -c \"import sysconfig; print(sysconfig.get_config_var('LIBDIR'))\"`"
        "/libpython3.X.so.1.0)"
    ), message


def test_a_cstr_fmu_libpython_of_another_cpython_is_said_when_another_is_taken(reactor, fake_libpython):
    """The FMU's own libpython is there: the instance is made with it, and the host is warned that
    the one it named was not taken, and why (FMI 2.0; the FMI 3.0 host turns logging off, and
    with it warnings)."""
    version = reactor[0]
    so = fake_libpython[0]
    rc, rows, err = run(reactor, CSTR_FMU_LIBPYTHON=so)
    assert rc == 0 and len(rows) == 3, err
    if version == 2:
        assert re.search(
            rf"\[host 1 \w+\] fmi2Instantiate: \$CSTR_FMU_LIBPYTHON = {re.escape(str(so))} could not be "
            rf"loaded; took \S+ instead",
            err,
        ), err  # fmi2Warning
        assert f"(tried: {so} ({WRONG}))" in err, err


def test_a_process_running_another_cpython_is_refused_naming_its_libpython(reactor, fake_libpython):
    """The process already has a libpython (LD_PRELOAD, as a host embedding Python has): the guard
    cannot load another beside it, so it refuses, naming the library and its version."""
    version = reactor[0]
    so = fake_libpython[0]
    message = refused(version, *run(reactor, LD_PRELOAD=so))
    assert (
        message == f"{instantiate(version)}: this process runs CPython 3.7 ({so}); the FMUs run on CPython 3.9-3.13"
    ), message


# -- resources URIs ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, said",
    [
        ("%zz", 'a malformed escape at "%zz"'),
        ("%0", 'a malformed escape at "%0"'),
        ("%5", 'a malformed escape at "%5"'),
        ("%00", "%00 (a NUL byte cannot be part of a path)"),
    ],
    ids=["zz", "0", "5", "00"],
)
def test_a_resources_uri_with_a_malformed_escape_or_a_nul_is_refused(reactor, bad, said):
    """In FMI 2.0's fmuResourceLocation and in an FMI 3.0 resourcePath given as a file: URI."""
    version, fmu = reactor[:2]
    uri = f"{fmu.resources}/{bad}"  # "%00": decoded, a NUL would cut the path back to the folder
    message = refused(version, *run(reactor, resources=uri))
    assert message.startswith(f"{instantiate(version)}: the resources URI {uri} has {said}"), message


def test_valid_escapes_of_a_resources_uri_are_decoded(reactor):
    """%20 (the space of the folder it is unzipped in) and %72 ('r'): the same rows as the plain
    location; in FMI 2.0's fmuResourceLocation and in an FMI 3.0 resourcePath given as a file: URI."""
    fmu = reactor[1]
    assert "unzipped%20dir" in fmu.resources
    rc, plain, err = run(reactor)
    assert rc == 0 and len(plain) == 3, err
    rc, rows, err = run(reactor, resources=fmu.resources)
    assert rc == 0 and rows == plain, err
    rc, rows, err = run(reactor, resources=fmu.resources.replace("/resources", "/%72esources"))
    assert rc == 0 and rows == plain, err


def test_an_fmi3_resource_path_is_a_native_path_where_a_percent_is_a_character(c_host3, fmus3, tmp_path):  # noqa: F811
    """FMI 3.0's resourcePath is a native path: a folder named "%zz %00" is just that folder."""
    fmu = Unzipped(fmus3["Reactor"], tmp_path / "odd %zz %00 name" / "Reactor")
    reactor = (3, fmu, c_host3, fmu.dir / "binaries" / "x86_64-linux" / "Reactor.so", str(fmu.dir / "resources") + "/")
    rc, rows, err = run(reactor)
    assert rc == 0 and len(rows) == 3, err


def test_a_resources_folder_named_with_a_literal_percent_20_is_refused(reactor, request, tmp_path):
    """A folder named with a literal "%20" (FMI 2.0: %2520 in the URI): pythonfmu and pythonfmu3
    would read it as a space, so no URI can give them the folder. Measured before this fix:
    SIGSEGV in pythonfmu's fmi2Instantiate, with nothing logged (FMI 2.0); "Unable to find class
    extending Fmi3SlaveBase!" and then a process that never ended (FMI 3.0)."""
    version, host = reactor[0], reactor[2]
    built = request.getfixturevalue("fmus3" if version == 3 else "fmus")
    fmu = Unzipped(built["Reactor"], tmp_path / "odd %20 name" / "Reactor")
    lib = fmu.dir / "binaries" / ("x86_64-linux" if version == 3 else "linux64") / "Reactor.so"
    resources = str(fmu.dir / "resources") + "/" if version == 3 else fmu.resources
    if version == 2:
        assert "odd%20%2520%20name" in resources
    message = refused(version, *run((version, fmu, host, lib, resources), timeout=120))
    assert (
        message == f'{instantiate(version)}: the resources folder {fmu.dir / "resources"} has "%20" in its '
        f"name, which pythonfmu reads as a space (it would not find the model there): unzip the FMU "
        f"into a folder without it"
    ), message


def unfound(text):
    """The slave class's bases over two lines: pythonfmu's scan of the file for the class
    extending Fmi2Slave/Fmi3Slave (a regular expression on one line) finds none."""
    new = re.sub(r"(?m)^(class \w+\(.*), (Fmi[23]Slave\):)$", r"\1,\n        \2", text)
    assert new != text, text
    return new


def raising(text):
    """The slave class (the last thing in the file) with a constructor that raises."""
    assert text.rstrip().splitlines()[-1].startswith("    "), text
    return text.rstrip() + "\n\n    def __init__(self, **kwargs):\n        raise RuntimeError('broken on purpose')\n"


@pytest.mark.parametrize("broken", [unfound, raising])
def test_a_host_gets_its_null_and_exits_when_the_model_cannot_be_made(reactor, broken):
    """pythonfmu's instantiation fails (no model class found; its constructor raises): the host
    gets its NULL with the reason and ends. Measured before this fix: FMI 3.0 with no class found,
    a process that never ended (pythonfmu3 kept the GIL of its failed instantiation, which its own
    interpreter thread needs at exit to end Python); FMI 2.0, a NULL with nothing logged."""
    version, fmu = reactor[:2]
    if broken is unfound and version == 2:
        pytest.skip(
            "pythonfmu (FMI 2.0) does not scan the file for its class: the FMI 2.0 slave class's "
            "line names no Fmi2Slave"
        )
    resources = fmu.dir / "resources"
    module = resources / ((resources / "slavemodule.txt").read_text().splitlines()[0] + ".py")
    module.write_text(broken(module.read_text()))
    message = refused(version, *run(reactor, timeout=120))
    assert "could not instantiate the model" in message, message
