"""Issue 11: the generic master's command line, ``python -m cosim``."""
import subprocess
import sys

import numpy as np
import pytest
from fmpy.util import read_csv

from cosim import Component, Connection, System, save_ssp


def cosim_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def loop_ssp(fixture_fmus, tmp_path_factory):
    system = System([Component("integrator", fixture_fmus["Integrator"], {"x0": 1.0}),
                     Component("gain", fixture_fmus["Gain"], {"k": -1.0})],
                    [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
                    stop_time=1.0, step_size=0.1)
    return save_ssp(system, tmp_path_factory.mktemp("cli") / "loop.ssp")


def test_simulate_writes_the_csv(loop_ssp, tmp_path):
    out = tmp_path / "r.csv"
    proc = cosim_cli("simulate", loop_ssp, "--stop-time", 2, "--step-size", 0.5, "--start-values",
                     "integrator.x0=2", "gain.k=-0.5", "--output-file", out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("complete: simulated 0.0 to 2.0 in 4 steps")
    res = read_csv(out)
    np.testing.assert_allclose(res["integrator.x"], 2.0 * 0.75 ** np.arange(5), rtol=1e-15)   # x += h*(-0.5 x)


def test_info_and_validate(loop_ssp):
    proc = cosim_cli("info", loop_ssp)
    assert proc.returncode == 0, proc.stderr
    for words in ("components:", "integrator", "gain.y -> integrator.u (Real)", "schedule", "algebraic loops: none"):
        assert words in proc.stdout, words
    proc = cosim_cli("validate", loop_ssp)
    assert proc.returncode == 0 and "valid: 2 components, 2 connections" in proc.stdout


@pytest.mark.parametrize("args,code,words", [
    (["simulate", "/nonexistent.ssp"], 2, "does not exist"),
    (["simulate", "LOOP", "--start-values", "gain.nope=1"], 2, "no variable 'nope'"),
    (["simulate", "LOOP", "--method", "newton"], 2, "invalid choice"),
    (["simulate", "LOOP", "--start-values", "novalue"], 2, "comp.var=VALUE"),
])
def test_errors_are_one_line_with_exit_codes(loop_ssp, args, code, words):
    proc = cosim_cli(*[loop_ssp if a == "LOOP" else a for a in args])
    assert proc.returncode == code, proc.stderr
    assert words in proc.stderr and "Traceback" not in proc.stderr


def test_failing_fmu_exits_1(stair_fmu, tmp_path):
    proc = cosim_cli("simulate", stair_fmu, "--stop-time", 1, "--step-size", 0.1, "--start-values",
                     "Stair.discard_after=0.3", "Stair.t_end=5")
    assert proc.returncode == 1 and "Stair: fmi2DoStep failed with status 2" in proc.stderr
    proc = cosim_cli("simulate", stair_fmu, "--stop-time", 3, "--step-size", 0.5, "--record", "Stair.counter",
                     "--output-file", tmp_path / "s.csv")
    assert proc.returncode == 0 and proc.stdout.startswith("terminated: Stair terminated")
    assert (tmp_path / "s.csv").read_text().splitlines()[-1] == "1.0,2"
