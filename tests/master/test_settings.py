"""Issue 28 item 1: a run's settings are one typed value, written once (cosim/settings.py).

The records are frozen, their defaults are the keyword form's, they are checked when made with
the messages of the keyword checks, the command line and simulate() give the same rows for the
same settings, and simulate() checks its settings once (counted on a real FMU run)."""

import dataclasses
import subprocess
import sys

import numpy as np
import pytest
from fmpy.util import read_csv

import cosim
from cosim import Component, Connection, FixedStep, RunSettings, System, SystemDescriptionError, VariableStep
from cosim import settings as settings_module


def loop(fx, **experiment):
    return System(
        [Component("integrator", fx["Integrator"], {"x0": 1.0}), Component("gain", fx["Gain"], {"k": -1.0})],
        [Connection("integrator.x", "gain.u"), Connection("gain.y", "integrator.u")],
        **({"stop_time": 1.0, "step_size": 0.1} | experiment),
    )


@pytest.mark.parametrize("record", [RunSettings(), FixedStep(), VariableStep()])
def test_the_records_are_frozen(record):
    name = dataclasses.fields(record)[0].name
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(record, name, 1.0)
    with pytest.raises((AttributeError, TypeError)):  # slots: no other attribute either
        record.extra = 1


def test_the_keyword_defaults_are_the_records_defaults(fixture_fmus):
    plain = cosim.simulate(loop(fixture_fmus))
    records = cosim.simulate(loop(fixture_fmus), run=RunSettings(), algorithm=FixedStep())
    assert plain.settings == records.settings
    assert plain.values.tobytes() == records.values.tobytes()
    assert cosim.settings.settings() == (RunSettings(), FixedStep())
    assert cosim.settings.settings(variable_step=True) == (RunSettings(), VariableStep())


def test_keywords_are_a_thin_form_of_the_records(fixture_fmus):
    kw = cosim.simulate(
        loop(fixture_fmus),
        stop_time=2.0,
        step_size=0.5,
        method="jacobi",
        parameters={"gain.k": -0.5},
        max_loop_iterations=7,
    )
    rec = cosim.simulate(
        loop(fixture_fmus),
        run=RunSettings(stop_time=2.0, step_size=0.5, parameters={"gain.k": -0.5}),
        algorithm=FixedStep(method="jacobi", max_loop_iterations=7),
    )
    assert kw.settings == rec.settings and kw.values.tobytes() == rec.values.tobytes()
    with cosim.Simulation(
        loop(fixture_fmus), run=RunSettings(stop_time=2.0), algorithm=FixedStep(max_loop_iterations=7)
    ) as sim:
        assert sim.run.stop_time == 2.0 and sim.max_loop_iterations == 7
        assert isinstance(sim.run, RunSettings) and not hasattr(sim, "_settings")


@pytest.mark.parametrize(
    "cls, field, bad, words",
    [
        (RunSettings, "stop_time", "1", "stop_time: '1' must be a number"),
        (RunSettings, "output_interval", 0.0, "output_interval: 0.0 must be a finite number > 0"),
        (RunSettings, "record", "x.y", "record: 'x.y' must be a list of \"component.variable\" names"),
        (RunSettings, "max_memory", 0, "max_memory: 0 must be an integer >= 1"),
        (RunSettings, "check_finite", 1, "check_finite: 1 must be True or False"),
        (FixedStep, "method", "euler", "method: 'euler' is not a method"),
        (FixedStep, "loop_tolerance", None, "loop_tolerance: None must be a finite number > 0"),
        (FixedStep, "max_loop_iterations", 0, "max_loop_iterations: 0 must be an integer >= 1"),
        (VariableStep, "rtol", -1.0, "rtol: -1.0 must be a finite number > 0"),
        (VariableStep, "at_min_step", "go", "at_min_step: 'go' is not a choice"),
    ],
)
def test_records_are_checked_when_made_with_the_keyword_messages(fixture_fmus, cls, field, bad, words):
    with pytest.raises(SystemDescriptionError) as made:
        cls(**{field: bad})
    assert str(made.value).startswith(words)
    with pytest.raises(SystemDescriptionError) as given:
        cosim.simulate(loop(fixture_fmus), **{field: bad})
    assert str(given.value) == str(made.value)


def test_a_record_with_its_own_keywords_is_refused(fixture_fmus):
    with pytest.raises(SystemDescriptionError, match="run: given with its own keywords"):
        cosim.simulate(loop(fixture_fmus), run=RunSettings(), stop_time=2.0)
    with pytest.raises(SystemDescriptionError, match="algorithm: .* must be a cosim.FixedStep"):
        cosim.simulate(loop(fixture_fmus), algorithm={"method": "jacobi"})
    with pytest.raises(TypeError, match="output_file"):
        cosim.Simulation(loop(fixture_fmus), output_file="x.csv")


def test_the_command_line_and_simulate_give_the_same_rows(fixture_fmus, tmp_path):
    ssp = cosim.save_ssp(loop(fixture_fmus), tmp_path / "loop.ssp")
    for options, algorithm in (
        (["--method", "jacobi"], FixedStep(method="jacobi")),
        (["--variable-step", "--rtol", "1e-3", "--atol", "1e-3"], VariableStep(rtol=1e-3, atol=1e-3)),
    ):
        out = tmp_path / "cli.csv"
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "cosim",
                "simulate",
                str(ssp),
                "--stop-time",
                "2",
                "--start-values",
                "gain.k=-0.5",
                "--output-file",
                str(out),
                *options,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        api = tmp_path / "api.csv"
        cosim.simulate(
            ssp, run=RunSettings(stop_time=2.0, parameters={"gain.k": -0.5}), algorithm=algorithm, output_file=api
        )
        assert out.read_bytes() == api.read_bytes()
        assert len(read_csv(out)) > 2


def test_simulate_checks_its_settings_once(fixture_fmus, monkeypatch):
    """Counted on a real run: each field check of the loop settings runs once per simulate()
    (before the records, check_run ran in simulate() and again in Simulation())."""
    calls = []
    real_integer = settings_module.integer

    def counting(name, value, **kw):
        calls.append(name)
        return real_integer(name, value, **kw)

    monkeypatch.setattr(settings_module, "integer", counting)
    res = cosim.simulate(loop(fixture_fmus), max_loop_iterations=5)
    assert res.status == "complete" and len(res.values) == 11
    assert calls.count("max_loop_iterations") == 1 and calls.count("max_memory") == 1
    runs = []
    real_check_run = cosim.master.check_run
    monkeypatch.setattr(cosim.master, "check_run", lambda **kw: runs.append(kw) or real_check_run(**kw))
    cosim.simulate(loop(fixture_fmus), variable_step=True)
    assert len(runs) == 1 and calls.count("max_loop_iterations") == 2


def test_the_defaults_are_written_once():
    """``max_loop_iterations``, the tolerances' defaults and the memory budget appear as
    defaults in cosim/settings.py only (the keyword bundle is not copied)."""
    from pathlib import Path

    root = Path(cosim.__file__).parent
    for path in root.rglob("*.py"):
        text = path.read_text()
        if path.name == "settings.py":
            assert "max_loop_iterations: int = 100" in text
            continue
        assert "max_loop_iterations=100" not in text, path
        assert "loop_tolerance=1e-12" not in text, path
        assert "4 * 1024**3" not in text, path
        assert "rtol=None, atol=None" not in text, path


def test_the_simulation_holds_typed_settings_with_the_defaults_filled_in(fixture_fmus):
    with cosim.Simulation(loop(fixture_fmus), variable_step=True) as sim:
        assert sim.algorithm == VariableStep() and sim.run == RunSettings()
        assert (sim.rtol, sim.atol) == (settings_module.VARIABLE_RTOL, settings_module.VARIABLE_ATOL)
        assert sim.min_step == 0.1 and sim.max_step == 1.0  # the step (default tolerances), the run
        assert sim.settings["min_step"] == 0.1 and sim.check_finite is True
        assert np.isfinite(sim.rtol)
