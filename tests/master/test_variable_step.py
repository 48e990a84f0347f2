"""Variable-step defaults that are never far more expensive than the fixed
default, output_interval in variable-step mode (steps land on the output points), and the
command line's --rtol --atol --min-step --max-step (issue 19 item 9)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.util import read_csv

import cosim
from cosim.system import Component, Connection, System
from cstr_cosim.fmu_build.closed_loop import closed_loop_system
from cstr_sfl import ConstantReference, ControllerParameters, PlantParameters
from cstr_sfl import references as R

DAHLQUIST = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2" / "Dahlquist.fmu"
CASE2 = {"controller.k1": -7.0, "controller.k2": -8.0, "controller.w2d": 1.0}


def case2_error(res):
    plant = PlantParameters(1.0, 1.0)
    cf = R.closed_form(plant, ControllerParameters(plant, -7.0, -8.0), (0.1, 0.1), res["time"], ConstantReference(1.0))
    return max(np.max(np.abs(res["reactor.w1"] - cf.w1)), np.max(np.abs(res["reactor.w2"] - cf.w2)))


def test_default_variable_step_is_about_as_accurate_as_the_fixed_default_in_far_fewer_steps(fmus, capsys):
    system = closed_loop_system(fmus["Reactor"].parent)  # the SSP's step 1e-3
    fixed = cosim.simulate(system, stop_time=2.0, parameters=CASE2)
    var = cosim.simulate(system, stop_time=2.0, parameters=CASE2, variable_step=True)
    assert var.settings["rtol"] == var.settings["atol"] == 0.03
    assert var.settings["min_step"] == fixed.settings["step_size"] == 1e-3
    assert np.all(np.diff(var["time"]) >= 1e-3 * (1 - 1e-12))  # never below the fixed step
    e_fixed, e_var = case2_error(fixed), case2_error(var)
    assert var.stats["steps"] * 5 <= fixed.stats["steps"] == 2000
    assert e_var <= 1.1 * e_fixed
    with capsys.disabled():
        print(
            f"\ncase 2, 2 s: fixed default {fixed.stats['steps']} steps, error {e_fixed:.3g}; "
            f"variable default {var.stats['steps']} steps (+{var.stats['rejected']} rejected), "
            f"error {e_var:.3g}"
        )


def loop(fx):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 1.0}), Component("gain", fx["Gain"], {"k": -0.5})],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        stop_time=5.0,
        step_size=0.01,
    )


def test_output_interval_in_variable_step_mode_lands_on_the_output_points(fixture_fmus):
    free = cosim.simulate(loop(fixture_fmus), variable_step=True, rtol=1e-2, atol=1e-2, max_step=2.0)
    assert len(free) != 11 and not np.all(np.isin(free["time"], 0.5 * np.arange(11)))
    res = cosim.simulate(
        loop(fixture_fmus), variable_step=True, rtol=1e-2, atol=1e-2, max_step=2.0, output_interval=0.5
    )
    np.testing.assert_array_equal(res["time"], 0.5 * np.arange(11))
    assert res.settings["output_interval"] == 0.5
    assert res.stats["steps"] >= 10
    np.testing.assert_allclose(res["integrator.x"], np.exp(-0.5 * res["time"]), atol=0.03)


def test_a_variable_step_advance_to_lands_on_the_time(fixture_fmus):
    with cosim.Simulation(loop(fixture_fmus), variable_step=True, rtol=1e-2, atol=1e-2) as sim:
        sim.initialize()
        assert sim.advance_to(1.2345) == 1.2345
        assert sim.result()["time"][-1] == 1.2345
        sim.advance_to(5.0)
        assert sim.result().status == "complete"


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.slow
def test_cli_variable_step_options_pass_through(tmp_path):
    proc = _cli(
        "simulate",
        str(DAHLQUIST),
        "--stop-time",
        "10",
        "--variable-step",
        "--rtol",
        "0.01",
        "--atol",
        "0.001",
        "--min-step",
        "0.01",
        "--max-step",
        "0.5",
        "--output-interval",
        "0.5",
        "--record",
        "x",
        "--output-file",
        "out.csv",
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stderr
    got = read_csv(tmp_path / "out.csv")
    want = cosim.simulate(
        DAHLQUIST,
        stop_time=10.0,
        variable_step=True,
        rtol=0.01,
        atol=0.001,
        min_step=0.01,
        max_step=0.5,
        output_interval=0.5,
        record=["x"],
    )
    np.testing.assert_array_equal(got["time"], 0.5 * np.arange(21))
    np.testing.assert_array_equal(got["x"], want["x"])
    proc = _cli("simulate", str(DAHLQUIST), "--stop-time", "10", "--variable-step", "--rtol", "-1", cwd=tmp_path)
    assert proc.returncode == 2 and "rtol" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
