"""The C hosts of tests/c_host, built once per test module (fixtures registered by
tests/conftest.py: `fmu_host` FMI 2.0, `c_host3` FMI 3.0, `c_host3_me` FMI 3.0 Model Exchange),
an FMU unzipped for them (`Unzipped`), this Python's shared libpython (`libpython`, or the test
skips), and valgrind's reports of memory errors (`memory_errors`)."""

import os
import re
import shutil
import subprocess
import sysconfig
import zipfile
from pathlib import Path

import pytest
from fmpy import read_model_description

C_HOST = Path(__file__).resolve().parents[1] / "c_host"


def libpython():
    """This Python's shared libpython, as the build records it."""
    libdir, soname = sysconfig.get_config_var("LIBDIR"), sysconfig.get_config_var("INSTSONAME")
    path = Path(libdir or "") / (soname or "")
    if not (sysconfig.get_config_var("Py_ENABLE_SHARED") and path.is_file()):
        pytest.skip(f"this Python has no shared libpython ({path})")
    return path


def _compiled(tmp_path_factory, source, name):
    """``tests/c_host/<source>`` compiled into a new folder as ``name``."""
    cc = shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")
    assert cc, "a C compiler is needed for the non-Python host tests"
    out = tmp_path_factory.mktemp(name) / name
    subprocess.run([cc, "-O2", "-o", str(out), str(C_HOST / source), "-ldl", "-lpthread"], check=True)
    return out


@pytest.fixture(scope="module")
def fmu_host(tmp_path_factory):
    return _compiled(tmp_path_factory, "fmu_host.c", "fmu_host")


@pytest.fixture(scope="module")
def c_host3(tmp_path_factory):
    return _compiled(tmp_path_factory, "fmu3_host.c", "fmu3_host")


@pytest.fixture(scope="module")
def c_host3_me(tmp_path_factory):
    """The FMI 3.0 Model Exchange host (forward Euler over the FMU's derivatives)."""
    return _compiled(tmp_path_factory, "fmu3_me_host.c", "fmu3_me_host")


class Unzipped:
    def __init__(self, fmu, where):
        with zipfile.ZipFile(fmu) as z:
            z.extractall(where)
        md = read_model_description(str(fmu))
        self.dir = Path(where)
        self.guid = md.guid
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        self.lib = self.dir / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
        self.resources = (self.dir / "resources").as_uri()


def memory_errors(stderr):
    """valgrind's reports of invalid reads, writes and frees (not CPython's own 'uninitialised
    value' noise, which appears without any FMU)."""
    blocks = re.split(r"\n==\d+== ?\n", stderr)
    return [
        b
        for b in blocks
        if re.search(r"Invalid (read|write|free)|Mismatched free", b) and not LD_SO_FALSE_POSITIVE.search(b)
    ]


# ld.so's word-wise strncmp over the strdup'ed RPATH of a library with $ORIGIN in it (numpy's,
# loaded by fmpy): valgrind reports it with or without any FMU in the process.
LD_SO_FALSE_POSITIVE = re.compile(
    r"at 0x[0-9A-F]+: strncmp \(strcmp-sse2\.S:\d+\)\n"
    r".*by 0x[0-9A-F]+: is_dst \(dl-load\.c"
)
