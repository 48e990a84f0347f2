"""The other tools users drop our FMUs and SSP into, each installed in a venv of its own.

`host_venv(name)` returns the venv folder of a host tool, creating it on first use (pip into
a fresh venv). `.ci/run` calls `python tests/support/host_venvs.py` first, so that CI installs every
host itself before the tests; locally the tests install what is missing on first use.

Where: `$CSTR_HOSTS_DIR` if set, else `~/.cache/cstr-cosim/hosts`. A venv is reused only
when its recorded requirement list is exactly the one below (`.requirements` in the venv).

OMSimulator's registry package cannot build on these machines; its wheel comes from the
shared folder (`../shared/wheels` beside the checkout, or `$CSTR_SHARED_DIR/wheels`). Where
that folder is absent (an unpacked sdist, a user's machine) `host_venv("omsimulator")` raises
`HostUnavailable`, and the tests skip it by name.
"""

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


class HostUnavailable(RuntimeError):
    """A host tool that cannot be had on this machine (the reason is the message)."""


def shared_dir():
    env = os.environ.get("CSTR_SHARED_DIR")
    return Path(env) if env else ROOT.parent / "shared"


def _omsimulator():
    wheels = sorted((shared_dir() / "wheels").glob("omsimulator-*.whl"))
    if not wheels:
        raise HostUnavailable(f"no omsimulator-*.whl in {shared_dir() / 'wheels'}")
    return [str(wheels[-1]), "requests", "lxml", "numpy"]


# name -> function giving the pip requirements (a function: some need files found at run time)
HOSTS = {
    "libcosim": lambda: ["libcosimpy==0.0.6", "numpy"],
    "omsimulator": _omsimulator,
    "ecos": lambda: ["ecospy==0.7.2", "tbb"],
}


def hosts_dir():
    env = os.environ.get("CSTR_HOSTS_DIR")
    return Path(env) if env else Path.home() / ".cache" / "cstr-cosim" / "hosts"


def host_venv(name):
    """The venv of host tool `name` (a key of HOSTS), installed on first use."""
    requirements = HOSTS[name]()
    venv = hosts_dir() / name
    stamp = venv / ".requirements"
    wanted = "\n".join(requirements) + "\n"
    if stamp.is_file() and stamp.read_text() == wanted:
        return venv
    venv.parent.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "venv", "--clear", str(venv)], check=True)
    py = venv / "bin" / "python"
    subprocess.run([str(py), "-m", "pip", "install", "-q", "--upgrade", "pip"], check=True)
    done = subprocess.run([str(py), "-m", "pip", "install", "-q", *requirements], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"pip install {' '.join(requirements)} into {venv} failed:\n{done.stderr[-2000:]}")
    stamp.write_text(wanted)
    return venv


def host_python(name):
    return host_venv(name) / "bin" / "python"


if __name__ == "__main__":
    for host in sys.argv[1:] or HOSTS:
        try:
            print(f"{host}: {host_venv(host)}")
        except HostUnavailable as exc:
            print(f"{host}: not available here ({exc})")
