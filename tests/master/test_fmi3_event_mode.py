"""FMI 3.0 co-simulation with event mode (issue 29 item 5, first part): an FMU that declares
hasEventMode is instantiated with eventModeUsed; after exitInitializationMode (then in Event
Mode) and after every fmi3DoStep that sets eventHandlingNeeded the master enters event mode,
calls fmi3UpdateDiscreteStates until no update is needed and enters step mode again.

Oracle: the Reference BouncingBall 3.0, whose doStep (Reference-FMUs src/fmi3Functions.c)
handles an event inside a step itself and leaves one found in its last internal step to the
master when event mode is used: the trace with event mode is the trace without it, bit for bit,
at any communication step, and its own CSV (fmusim's); an event left unhandled would keep the
ball falling through the floor.
"""

from pathlib import Path

import numpy as np
import pytest

import cosim

FMU = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3" / "BouncingBall.fmu"


@pytest.mark.parametrize("h", [0.01, 0.003, 0.1])
def test_event_mode_events_are_handled_by_the_master(h):
    used = cosim.simulate(FMU, step_size=h)
    inside = cosim.simulate(FMU, step_size=h, event_mode=False)
    assert used.status == inside.status == "complete"
    assert used.values.tobytes() == inside.values.tobytes()
    assert "events" not in inside.stats
    if h != 0.1:  # (at 0.1 no bounce falls in a step's last internal step)
        assert used.stats["events"] >= 1
    assert np.min(used["h"]) > -0.05  # bounced, never through the floor


def test_event_mode_matches_the_reference_fmus_own_csv():
    r = cosim.simulate(FMU)
    csv = np.genfromtxt(FMU.with_name("BouncingBall_out.csv"), delimiter=",", names=True)
    assert np.array_equal(r["time"], csv["time"])
    assert np.max(np.abs(r["h"] - csv["h"])) < 1e-12 and np.max(np.abs(r["v"] - csv["v"])) < 1e-12


def test_event_mode_is_a_boolean_setting():
    with pytest.raises(cosim.SystemDescriptionError, match="event_mode"):
        cosim.simulate(FMU, event_mode="yes")


def test_command_line_no_event_mode(tmp_path):
    import subprocess
    import sys

    outs = []
    for extra in ([], ["--no-event-mode"]):
        out = tmp_path / f"bb{len(extra)}.csv"
        proc = subprocess.run(
            [sys.executable, "-m", "cosim", "simulate", FMU, "--step-size", "0.003", "--output-file", out, *extra],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode == 0, proc.stderr
        assert ("events handled by the master" in proc.stdout) == (not extra), proc.stdout
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
