"""Model Exchange components in a system (issue 29 item 1): integrated together as one ODE,
their connections exchanged inside the right-hand side; co-simulation components and input
tables exchange with them at the communication points.

Oracles: closed forms. Two IntegratorME fixtures (plain C, ME only: x' = k u) in a ring are the
harmonic oscillator x_a = cos t, x_b = sin t - exchanged only at communication points (as a
co-simulation of the two would) the ring is off by about the step; integrated together it is
within the solver's tolerance. The Reference VanDerPol as an ME component against Radau at 1e-12.
"""

import zipfile
from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import SystemDescriptionError

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def ring(fmu, **system):
    a = cosim.Component("a", fmu, parameters={"k": -1.0, "x0": 1.0})
    b = cosim.Component("b", fmu)
    connections = [cosim.Connection("a.x", "b.u"), cosim.Connection("b.x", "a.u")]
    return cosim.System([a, b], connections, stop_time=10.0, step_size=0.01, **system)


def test_connected_me_fmus_are_one_ode(integrator_me_fmu):
    r = cosim.simulate(ring(integrator_me_fmu))
    assert r.status == "complete", r.message
    t = r["time"]
    assert len(t) == 1001 and t[-1] == 10.0
    err = max(np.max(np.abs(r["a.x"] - np.cos(t))), np.max(np.abs(r["b.x"] - np.sin(t))))
    assert err < 1e-6, err
    # the same ring exchanged only at the communication points lags by a step: far worse
    h = 0.01
    x = np.array([1.0, 0.0])
    for _ in range(1000):  # each integrated exactly over the step from the other's held value
        x = np.array([x[0] - h * x[1], x[1] + h * x[0]])
    assert abs(x[0] - np.cos(10.0)) > 1000 * err


def test_an_input_table_drives_an_me_component(integrator_me_fmu):
    """An input table sets the ME component's input at each communication point (held over
    the step: the integrator restarted there): u = 2 t on the grid gives x = sum of the held
    values times h, exactly as a sampled input."""
    system = cosim.System([cosim.Component("a", integrator_me_fmu)], stop_time=1.0, step_size=0.1)
    grid = np.linspace(0.0, 1.0, 11)
    signals = np.zeros(11, dtype=[("time", float), ("a.u", float)])
    signals["time"], signals["a.u"] = grid, 2.0 * grid
    r = cosim.simulate(system, input=signals, record=["a.x"])
    # held at the communication point (as every input the master sets): x(t_k) = sum_{j<k} u(t_j) h
    held = np.concatenate([[0.0], np.cumsum(2.0 * grid[:-1] * 0.1)])
    assert np.allclose(r["a.x"], held, rtol=0, atol=1e-9), r["a.x"]


@pytest.mark.parametrize("version", ["reference-fmi2", "reference-fmi3"])
def test_fmi_type_runs_a_systems_components_as_me_and_cs_reads_them(version):
    """``fmi_type="ModelExchange"`` on a system: its components without an implementation run as
    ME; a co-simulation component (implementation "CoSimulation") reads the ME component's
    output at each communication point (Feedthrough passes it on)."""
    from scipy.integrate import solve_ivp

    vdp = cosim.Component("vdp", FIXTURES / version / "VanDerPol.fmu")
    ft = cosim.Component("ft", FIXTURES / version / "Feedthrough.fmu", implementation="CoSimulation")
    system = cosim.System(
        [vdp, ft], [cosim.Connection("vdp.x0", "ft.Float64_continuous_input")], stop_time=5.0, step_size=0.01
    )
    r = cosim.simulate(system, fmi_type="ModelExchange", record=["ft.Float64_continuous_output", "vdp.x1"])
    t = r["time"]
    sol = solve_ivp(
        lambda _, x: [x[1], (1 - x[0] ** 2) * x[1] - x[0]],
        (0, 5),
        [2.0, 0.0],
        "Radau",
        t_eval=t,
        rtol=1e-12,
        atol=1e-12,
    )
    assert np.max(np.abs(r["vdp.x0"] - sol.y[0])) < 1e-5
    assert np.array_equal(r["ft.Float64_continuous_output"], r["vdp.x0"])


def test_the_ssd_implementation_attribute_round_trips(integrator_me_fmu, tmp_path):
    system = ring(integrator_me_fmu)
    for c in system.components:
        c.implementation = "ModelExchange"
    ssp = cosim.save_ssp(system, tmp_path / "ring.ssp", version="2.0")
    with zipfile.ZipFile(ssp) as z:
        ssd = z.read("SystemStructure.ssd").decode()
    assert ssd.count('implementation="ModelExchange"') == 2
    loaded = cosim.load_system(ssp)
    assert [c.implementation for c in loaded.components] == ["ModelExchange", "ModelExchange"]
    assert cosim.simulate(loaded).values.tobytes() == cosim.simulate(system).values.tobytes()
    loaded.close()


VDP = {v: FIXTURES / f"reference-fmi{v}" / "VanDerPol.fmu" for v in (2, 3)}


def vdp_system(version):
    """The Reference VanDerPol as an ME component, read by a co-simulation Feedthrough."""
    comps = [
        cosim.Component("v", VDP[version], implementation="ModelExchange"),
        cosim.Component("f", FIXTURES / "reference-fmi2" / "Feedthrough.fmu"),
    ]
    return cosim.System(comps, [cosim.Connection("v.x0", "f.Float64_continuous_input")], stop_time=6.0, step_size=0.1)


@pytest.mark.parametrize("version", [2, 3])
def test_a_saved_state_of_me_components_restores_the_same_run(version):
    """The members' FMU states and the group's next event; CVODE restarts at the saved point in
    both timelines, so the rows after a restore are those of the run through that point."""
    with cosim.Simulation(vdp_system(version)) as sim:
        sim.initialize()
        sim.advance_to(2.0)
        saved = sim.save_state()
        sim.advance_to(6.0)
        first = sim.result().values.copy()
        sim.restore_state(saved)
        sim.advance_to(6.0)
        again = sim.result().values
    assert first.tobytes() == again.tobytes()
    plain = cosim.simulate(vdp_system(version))  # no saved point: within the solver's tolerance
    assert np.max(np.abs(plain["v.x0"] - first["v.x0"])) < 1e-6


def test_me_components_in_the_variable_step_mode(tmp_path):
    """Step doubling over the ME group (its FMU states, CVODE restarted after each rollback): the
    rows at the accepted steps are the ODE's, within the ME solver's tolerance of Radau at 1e-12."""
    from scipy.integrate import solve_ivp

    res = cosim.simulate(vdp_system(2), variable_step=True, rtol=1e-3, atol=1e-3)
    assert res.status == "complete", res.message
    t = res["time"]
    assert len(t) > 5 and t[-1] == 6.0
    ref = solve_ivp(
        lambda _, y: [y[1], (1 - y[0] ** 2) * y[1] - y[0]],
        (0.0, 6.0),
        [2.0, 0.0],
        method="Radau",
        rtol=1e-12,
        atol=1e-12,
        t_eval=t,
    )
    assert np.max(np.abs(res["v.x0"] - ref.y[0])) < 1e-5


def test_what_me_components_cannot_do_is_refused_by_name(integrator_me_fmu, fixture_fmus):
    with pytest.raises(SystemDescriptionError, match="cannot get and set its FMU state as Model Exchange"):
        cosim.simulate(ring(integrator_me_fmu), variable_step=True)
    with cosim.Simulation(ring(integrator_me_fmu)) as sim:
        sim.initialize()
        with pytest.raises(SystemDescriptionError, match=r"canGetAndSetFMUstate is false as Model Exchange"):
            sim.save_state()
    cs_only = cosim.System([cosim.Component("g", fixture_fmus["Gain"], implementation="ModelExchange")])
    with pytest.raises(SystemDescriptionError, match="Gain.fmu has no Model Exchange interface"):
        cosim.simulate(cs_only, stop_time=1.0, step_size=0.1)
    with pytest.raises(SystemDescriptionError, match="implementation"):
        cosim.Component("g", fixture_fmus["Gain"], implementation="Hybrid")
    with pytest.raises(SystemDescriptionError, match="has no co-simulation interface"):
        cosim.simulate(
            cosim.System([cosim.Component("a", integrator_me_fmu, implementation="CoSimulation")]),
            stop_time=1.0,
            step_size=0.1,
        )


def test_command_line_runs_a_systems_components_as_me(integrator_me_fmu, tmp_path):
    import subprocess
    import sys

    ssp = cosim.save_ssp(ring(integrator_me_fmu), tmp_path / "ring.ssp")  # no implementation named
    out = tmp_path / "ring.csv"
    proc = subprocess.run(
        [sys.executable, "-m", "cosim", "simulate", ssp, "--fmi-type", "ModelExchange", "--output-file", out],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    rows = np.genfromtxt(out, delimiter=",", names=True)
    assert np.max(np.abs(rows["ax"] - np.cos(rows["time"]))) < 1e-6


def test_one_me_fmu_driven_by_an_input_table(integrator_me_fmu):
    """One FMU as ME with an input table: run as the one ME component of a system (plain names),
    the input held over each step as in a system."""
    grid = np.linspace(0.0, 1.0, 11)
    signals = np.zeros(11, dtype=[("time", float), ("u", float)])
    signals["time"], signals["u"] = grid, 2.0 * grid
    r = cosim.simulate(integrator_me_fmu, input=signals, stop_time=1.0, step_size=0.1)
    assert r.columns == ["time", "x"]
    assert np.allclose(r["x"], np.concatenate([[0.0], np.cumsum(2.0 * grid[:-1] * 0.1)]), rtol=0, atol=1e-9)
    again = cosim.simulate(integrator_me_fmu, input=signals, stop_time=1.0, step_size=0.1, rtol=1e-6)  # its solver's
    assert np.allclose(again["x"], r["x"], rtol=0, atol=1e-6)


def test_the_me_solvers_tolerances_of_a_system_are_applied(integrator_me_fmu, fixture_fmus):
    """me_rtol/me_atol (--me-rtol/--me-atol): the ring's error follows them; a system without
    ME components refuses them by name (they would not be applied)."""
    t_err = {}
    for rtol in (None, 1e-4):
        system = ring(integrator_me_fmu)
        for c in system.components:
            c.implementation = "ModelExchange"
        r = cosim.simulate(system, me_rtol=rtol, me_atol=None if rtol is None else 1e-6)
        t_err[rtol] = float(np.max(np.abs(r["a.x"] - np.cos(r["time"]))))
    assert t_err[None] < 1e-6 < t_err[1e-4], t_err
    with pytest.raises(SystemDescriptionError, match="^me_rtol: is the Model Exchange solver's: this system has no"):
        cosim.simulate(
            cosim.System([cosim.Component("g", fixture_fmus["Gain"])], stop_time=1.0, step_size=0.1), me_rtol=1e-6
        )
    with pytest.raises(SystemDescriptionError, match="me_rtol"):
        cosim.simulate(integrator_me_fmu, rtol=1e-6, me_rtol=1e-6, stop_time=1.0, step_size=0.1)


@pytest.mark.parametrize("version", ["reference-fmi2", "reference-fmi3"])
def test_events_inside_a_systems_steps(version):
    """State events of an ME component in a system (BouncingBall: its indicator's roots inside
    the macro steps, handled there) give the rows of the single-FMU ME run at the grid points;
    time events and terminateSimulation (Stair: a time event every second, the end at t = 9)
    end the system's run "terminated" with the rows so far."""
    bb = FIXTURES / version / "BouncingBall.fmu"
    alone = cosim.simulate(bb, fmi_type="ModelExchange")
    system = cosim.System([cosim.Component("bb", bb, implementation="ModelExchange")], stop_time=3.0, step_size=0.01)
    r = cosim.simulate(system, record=["bb.h", "bb.v"])
    assert r.status == "complete" and r.stats["events"] >= 8
    last = alone.values[np.diff(alone["time"], append=np.inf) > 0]  # one row per time (after its event)
    grid = last[np.isin(last["time"], r["time"])]
    assert np.array_equal(r["time"], grid["time"])
    assert np.max(np.abs(r["bb.h"] - grid["h"])) < 1e-7 and np.max(np.abs(r["bb.v"] - grid["v"])) < 1e-6
    stair = cosim.System(
        [cosim.Component("s", FIXTURES / version / "Stair.fmu", implementation="ModelExchange")],
        stop_time=10.0,
        step_size=0.2,
    )
    r = cosim.simulate(stair, record=["s.counter"])
    assert r.status == "terminated" and "terminateSimulation" in r.message, r.message
    assert r["time"][-1] <= 9.0 + 1e-9
    assert np.all(r["s.counter"] == np.floor(r["time"] + 1e-9) + 1)


def test_a_failing_me_component_names_itself_and_keeps_the_rows(integrator_me_fmu, tmp_path, capfd):
    """fmi2GetDerivatives fails inside CVODE's right-hand side after t = 0.5: the error is the
    FMU's (component, function, time), not CVODE's, the rows so far are kept (``exc.result``,
    the output file's ``.incomplete.csv``), and nothing else is printed."""
    system = ring(integrator_me_fmu)
    system.components[1].parameters["fail_after"] = 0.5
    out = tmp_path / "ring.csv"
    with pytest.raises(cosim.CosimError) as info:
        cosim.simulate(system, output_file=out)
    exc = info.value
    assert exc.component == "b" and exc.function == "fmi2GetDerivatives", str(exc)
    assert 0.5 < exc.time < 0.5 + 10.0 / 50, exc.time  # (an internal step: at most the run / 50)
    rows = exc.result  # up to the step in which CVODE first evaluated past 0.5 (it steps past its output point)
    assert rows.status == "incomplete" and len(rows) in (50, 51) and rows["time"][-1] >= 0.49 - 1e-12
    assert np.max(np.abs(rows["a.x"] - np.cos(rows["time"]))) < 1e-6
    assert out.with_name("ring.incomplete.csv").is_file()
    assert "[ERROR]" not in capfd.readouterr().err  # SUNDIALS' own printing handler is off: one error, ours
