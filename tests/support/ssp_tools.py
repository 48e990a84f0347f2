"""Paper case 2 in the SSP tools (libcosim, OMSimulator), each run by its own venv's python
(support/host_venvs.py) on a script of host_scripts/: the .ssp, the host's environment, its log's
complaints, and its trace against our master's on our grid."""

import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim.ssp import save_ssp
from cstr_cosim.cases import load_case
from cstr_cosim.fmu_build.closed_loop import closed_loop_system
from support.host_venvs import HostUnavailable, host_python

HOSTS = Path(__file__).resolve().parent / "host_scripts"
NAMES = ["reactor.w1", "reactor.w2", "controller.u"]
AGREEMENT = 1e-13  # measured 3.3e-14 (libcosim), 3.6e-15 (OMSimulator)


def case2_ssp(fmus, path, step_size):
    """Paper case 2 as an .ssp: the committed case's FMU parameters bound on the components."""
    case = load_case("case2")
    params = case.fmu_parameters(*case.runs()["main"])
    system = closed_loop_system(
        Path(fmus["Reactor"]).parent, stop_time=case.experiment["stop_time"], step_size=step_size
    )
    for comp in system.components:
        comp.parameters.update({k.split(".", 1)[1]: v for k, v in params.items() if k.startswith(comp.name + ".")})
    return save_ssp(system, path)


def host_env():
    env = dict(os.environ)
    for name in ("PYTHONPATH", "PYTHONHOME", "LD_PRELOAD"):  # the host venv's python, alone
        env.pop(name, None)
    return env


def run_host(host, args, cwd):
    try:
        python = host_python(host)
    except HostUnavailable as exc:
        pytest.skip(f"{host} is not available here: {exc}")
    done = subprocess.run(
        [str(python), *map(str, args)], cwd=cwd, env=host_env(), capture_output=True, text=True, timeout=600
    )
    log = done.stdout + done.stderr
    assert done.returncode == 0, f"{host} failed (exit {done.returncode}):\n{log[-3000:]}"
    return done.stdout, log


def complaints(log):
    """The lines of a host's log that report an error or a warning (a count of 0 excepted)."""
    return [
        line
        for line in log.splitlines()
        if re.search(r"error|warning|\binf\b", line, re.I) and not re.search(r"\b0 (errors|warnings)\b", line)
    ]


def compare(host_rows, ssp, method):
    """max |host - ours| per variable, the host's rows matched to our grid t_n = n*h."""
    ours = cosim.simulate(ssp, method=method, record=NAMES)
    h = ours.settings["step_size"]
    n = np.rint(host_rows["time"] / h).astype(int)
    assert np.max(np.abs(ours["time"][n] - host_rows["time"])) < 1e-9
    assert n[-1] == len(ours["time"]) - 1, "the host stopped before the stop time"
    assert np.array_equal(np.diff(n), np.ones(len(n) - 1, dtype=int)), "the host skipped or repeated a step"
    return {name: float(np.max(np.abs(ours[name][n] - host_rows[name]))) for name in NAMES}


def read_rows(text):
    return np.genfromtxt(text.splitlines(), delimiter=",", names=True, deletechars="")
