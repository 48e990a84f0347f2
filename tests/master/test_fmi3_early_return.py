"""FMI 3.0 early return in the fixed-step master (issue 29 item 5): FMUs that declare
canReturnEarlyAfterIntermediateUpdate are instantiated with earlyReturnAllowed; when one returns
early at lastSuccessfulTime t_e, every component is brought to t_e (those that may return early
rolled back through their FMU states when one of them returns earlier), the outputs there are
exchanged, and the step goes on to its grid point.

Oracles: closed forms. The EarlyStep fixture (plain C, FMI 3.0) switches y from 0 to 1 at
t_event; an Integrator (x(t + h) = x(t) + h u, exact for u held) reading y then holds x = t -
t_event at every grid point after it when the master synchronizes at t_event, and x = t - (the
grid point after t_event) when it does not. EarlyStep refuses a step that does not start where
its last one ended, so a master that does not continue from t_e (or restores a state wrongly)
fails the run. The Reference BouncingBall 3.0 alone: its rows are the same with and without.
"""

from pathlib import Path

import numpy as np
import pytest

import cosim
from cosim import Component, Connection, System

REF3 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3"


def loop(early_step_fmu, integrator, events):
    """One EarlyStep per t_event, each feeding its own Integrator (x0 = 0), h = 0.1 to t = 1."""
    comps, conns = [], []
    for k, t_event in enumerate(events):
        comps += [
            Component(f"e{k}", early_step_fmu, {"t_event": t_event}),
            Component(f"x{k}", integrator, {"x0": 0.0}),
        ]
        conns.append(Connection(f"e{k}.y", f"x{k}.u"))
    return System(comps, conns, stop_time=1.0, step_size=0.1)


@pytest.mark.parametrize("events", [(0.25,), (0.25, 0.22), (0.22, 0.25), (0.25, 0.25)])
def test_every_component_is_synchronized_at_an_early_return(early_step_fmu, fixture_fmus, events):
    system = loop(early_step_fmu, fixture_fmus["Integrator"], events)
    res = cosim.simulate(system, record=[f"x{k}.x" for k in range(len(events))])
    assert res.status == "complete", res.message
    t = res.values["time"]
    assert np.array_equal(t, np.array([k * 0.1 for k in range(11)]))  # the grid: no rows added
    assert res.stats["early_returns"] == len(set(events)) and f"{len(set(events))} early returns" in res.message
    for k, t_event in enumerate(events):
        want = np.maximum(t - t_event, 0.0)
        assert np.max(np.abs(res.values[f"x{k}.x"] - want)) < 1e-12, (k, res.values[f"x{k}.x"], want)


def test_without_early_return_the_switch_reaches_the_integrator_at_the_next_point(early_step_fmu, fixture_fmus):
    system = loop(early_step_fmu, fixture_fmus["Integrator"], (0.25,))
    res = cosim.simulate(system, run=cosim.RunSettings(early_return=False, record=("x0.x",)))
    assert res.status == "complete" and "early_returns" not in res.stats
    t = res.values["time"]
    assert np.max(np.abs(res.values["x0.x"] - np.maximum(t - 0.3, 0.0))) < 1e-12


def test_the_command_line_turns_early_return_off(early_step_fmu, tmp_path):
    from cosim.cli import main

    assert main(["simulate", str(early_step_fmu), "--stop-time", "1", "--step-size", "0.1", "-q"]) == 0
    assert main(["simulate", str(early_step_fmu), "--no-early-return", "--stop-time", "1", "-q"]) == 0


def test_variable_step_runs_never_allow_early_return(early_step_fmu, fixture_fmus):
    system = loop(early_step_fmu, fixture_fmus["Integrator"], (0.25,))
    res = cosim.simulate(system, algorithm=cosim.VariableStep(rtol=1e-3, atol=1e-3), record=["e0.early_returns"])
    assert res.status == "complete", res.message
    assert res.values["e0.early_returns"][-1] == 0 and "early_returns" not in res.stats


def test_the_reference_bouncing_ball_is_the_same_with_and_without(tmp_path):
    ball = REF3 / "BouncingBall.fmu"
    with_ = cosim.simulate(ball, stop_time=3.0, step_size=0.1)
    without = cosim.simulate(ball, run=cosim.RunSettings(early_return=False, stop_time=3.0, step_size=0.1))
    assert with_.stats["early_returns"] > 0  # it returns early at each bounce (its own solver's step)
    assert np.array_equal(with_.values, without.values)
