"""One FMU for tools that take one: fmu-manipulation-toolbox's FMU container of Reactor +
Controller, built with `fmucontainer` from freshly built FMUs, run with fmpy.

Case 2's parameters are baked into the container's description (START rows). Built with
`-sequential` it steps the FMUs in order and gives exactly the golden case-2 trace
(`artifacts/reference/case2.csv`, our Gauss-Seidel master); the default (parallel) container
exchanges after all steps: exactly our method="jacobi" run. The container's C library loads
our FMUs' libraries into this Python process, so it needs no preload.
"""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy import simulate_fmu
from fmpy.util import read_csv

from support.host_cases import case2_parameters, case2_ssp, our_trace

ROOT = Path(__file__).resolve().parents[2]
FMU_FILES = {"reactor": "Reactor.fmu", "controller": "Controller.fmu"}
# exposed outputs of the container -> our trace's columns
OUTPUTS = {"w1": "reactor.w1", "w2": "reactor.w2", "u": "controller.u"}
# the container's own start-up messages, which it logs as warnings and errors
BANNER = re.compile(r"FMUContainer 'V[\d.]+'$|Solver configure\.+$|Container use \w+ mode")


def container_csv(parameters):
    """fmucontainer's CSV description: the loop, the outputs, case 2's values as START rows."""
    rows = [
        "rule;from_fmu;from_port;to_fmu;to_port",
        "FMU;Reactor.fmu;;;",
        "FMU;Controller.fmu;;;",
        "LINK;Reactor.fmu;w1;Controller.fmu;w1",
        "LINK;Reactor.fmu;w2;Controller.fmu;w2",
        "LINK;Controller.fmu;u;Reactor.fmu;u",
    ]
    rows += [f"OUTPUT;{FMU_FILES[o.split('.')[0]]};{o.split('.')[1]};;{name}" for name, o in OUTPUTS.items()]
    rows += [f"START;{FMU_FILES[k.split('.')[0]]};{k.split('.')[1]};{v!r};" for k, v in parameters.items()]
    return "\n".join(rows) + "\n"


def build_container(fmus, folder, sequential):
    folder.mkdir()
    for f in FMU_FILES.values():
        shutil.copy(fmus[f[:-4]], folder / f)
    (folder / "loop.csv").write_text(container_csv(case2_parameters()))
    cmd = [
        str(Path(sys.executable).with_name("fmucontainer")),
        "-container",
        "loop.csv:0.001",
        "-fmu-directory",
        str(folder),
        "-no-auto-input",
        "-no-auto-output",
    ]
    done = subprocess.run(
        cmd + (["-sequential"] if sequential else []), cwd=folder, capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0 and (folder / "loop.fmu").is_file(), done.stdout + done.stderr
    return folder / "loop.fmu"


def run_container(fmu):
    """fmpy on the container, h = 0.001 to t = 10; its rows and its warnings and errors."""
    messages = []

    def logger(env, instance, status, category, message):
        messages.append((status, message.decode(errors="replace")))

    res = simulate_fmu(
        str(fmu),
        stop_time=10.0,
        step_size=1e-3,
        output_interval=1e-3,
        output=list(OUTPUTS),
        logger=logger,
        debug_logging=True,
    )
    bad = [m for s, m in messages if s >= 1 and not BANNER.match(m)]  # fmi2Warning and worse
    return res, bad


@pytest.fixture(scope="module")
def containers(fmus, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("container")
    return {
        "sequential": build_container(fmus, tmp / "sequential", True),
        "parallel": build_container(fmus, tmp / "parallel", False),
        "tmp": tmp,
    }


def max_diff(res, ref):
    assert len(res) == len(ref) == 10001
    assert np.array_equal(res["time"], ref["time"])
    return max(np.abs(res[name] - ref[col]).max() for name, col in OUTPUTS.items())


@pytest.mark.slow
def test_sequential_container_gives_the_golden_case2_trace(containers):
    res, bad = run_container(containers["sequential"])
    assert not bad, bad
    golden = read_csv(ROOT / "artifacts" / "reference" / "case2.csv")
    assert max_diff(res, golden) == 0.0
    assert res["w2"][-1] == pytest.approx(1.0, abs=1e-3)


def test_parallel_container_is_our_jacobi_run(containers, fmus):
    res, bad = run_container(containers["parallel"])
    assert not bad, bad
    ssp = case2_ssp(fmus["Reactor"].parent, containers["tmp"] / "case2.ssp")
    assert max_diff(res, our_trace(ssp, "jacobi").values) == 0.0
    golden = read_csv(ROOT / "artifacts" / "reference" / "case2.csv")
    assert max_diff(res, golden) > 1e-3  # and not the Gauss-Seidel trace
