"""Model Exchange FMUs (issue 29 items 1 to 3): one FMU as ME, its state, time and step events.

Oracles: the exact answers of the Reference FMUs (tests/fixtures/reference-fmi2, -fmi3):
Dahlquist x = exp(-k t) (k = 1), VanDerPol solve_ivp Radau at rtol = atol = 1e-12 of the
equations of its documentation (x0' = x1, x1' = mu (1 - x0^2) x1 - x0, mu = 1, x(0) = (2, 0));
and fmpy.simulate_fmu(fmi_type="ModelExchange") at its defaults on the same FMU, which ours at
its defaults must beat by 10x (computed here, not remembered).
"""

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import cosim
from cosim import SystemDescriptionError
from cosim.fmi_me import Model2, Model3, model_class

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
VERSIONS = ("reference-fmi2", "reference-fmi3")


def vdp_exact(t):
    def f(_, x):
        return [x[1], (1.0 - x[0] ** 2) * x[1] - x[0]]

    sol = solve_ivp(f, (0.0, float(t[-1])), [2.0, 0.0], method="Radau", rtol=1e-12, atol=1e-12, t_eval=t)
    return sol.y


def error(name, values):
    t = np.asarray(values["time"], dtype=float)
    if name == "Dahlquist":
        return float(np.max(np.abs(values["x"] - np.exp(-t))))
    y = vdp_exact(t)
    return float(max(np.max(np.abs(values["x0"] - y[0])), np.max(np.abs(values["x1"] - y[1]))))


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("name,bound", [("Dahlquist", 1e-6), ("VanDerPol", 1e-5)])
def test_me_against_the_exact_answer_and_ten_times_closer_than_fmpy(version, name, bound):
    fmu = FIXTURES / version / f"{name}.fmu"
    ours = cosim.simulate(fmu, fmi_type="ModelExchange")
    assert ours.settings["fmi_type"] == "ModelExchange"
    assert ours.settings["rtol"] == 1e-8 and ours.settings["atol"] == 1e-10
    stop = {"Dahlquist": 10.0, "VanDerPol": 20.0}[name]
    assert ours["time"][0] == 0.0 and ours["time"][-1] == stop
    ours_error = error(name, ours)
    theirs_error = error(name, fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange"))
    assert ours_error < bound
    assert ours_error * 10 <= theirs_error, (ours_error, theirs_error)


@pytest.mark.parametrize("version", VERSIONS)
def test_me_tolerances_are_the_solvers(version):
    """rtol/atol reach CVODE: looser tolerances give a larger error (and not the CS run)."""
    fmu = FIXTURES / version / "VanDerPol.fmu"
    loose = cosim.simulate(fmu, fmi_type="ModelExchange", rtol=1e-4, atol=1e-6)
    tight = cosim.simulate(fmu, fmi_type="ModelExchange")
    assert loose.settings["rtol"] == 1e-4
    assert error("VanDerPol", loose) > 10 * error("VanDerPol", tight)


@pytest.mark.parametrize("version", VERSIONS)
def test_me_parameter_reaches_the_model(version):
    fmu = FIXTURES / version / "Dahlquist.fmu"
    r = cosim.simulate(fmu, fmi_type="ModelExchange", parameters={"k": 2.0})
    assert np.max(np.abs(r["x"] - np.exp(-2.0 * r["time"]))) < 1e-6


def test_cs_stays_the_default_for_an_fmu_with_both_interfaces():
    fmu = FIXTURES / "reference-fmi2" / "Dahlquist.fmu"
    cs = cosim.simulate(fmu)
    assert cs.settings.get("fmi_type") != "ModelExchange"
    assert cosim.simulate(fmu, fmi_type="CoSimulation").values.tobytes() == cs.values.tobytes()
    # the Reference Dahlquist's CS is forward Euler at the step: far from exp(-t), unlike ME
    assert error("Dahlquist", cs) > 1e-3


def me_only(src, tmp_path):
    """A copy of ``src`` whose modelDescription has no <CoSimulation> element."""
    out = tmp_path / src.name
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(out, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "modelDescription.xml":
                text = data.decode("utf-8")
                element = (
                    r"<CoSimulation\b.*?</CoSimulation>" if "</CoSimulation>" in text else r"<CoSimulation\b[^>]*/>"
                )
                text = re.sub(element, "", text, flags=re.S)
                data = text.encode("utf-8")
            zout.writestr(info, data)
    return out


@pytest.mark.parametrize("version", VERSIONS)
def test_an_me_only_fmu_runs_as_me_without_asking(version, tmp_path):
    fmu = me_only(FIXTURES / version / "Dahlquist.fmu", tmp_path)
    assert fmpy.read_model_description(str(fmu)).coSimulation is None
    r = cosim.simulate(fmu)
    assert r.settings["fmi_type"] == "ModelExchange"
    assert error("Dahlquist", r) < 1e-6
    with pytest.raises(SystemDescriptionError, match="has no co-simulation interface"):
        cosim.simulate(fmu, fmi_type="CoSimulation")


def bounces(values):
    """The times of the events (a row before and a row after at the same time) and the rows."""
    t = np.asarray(values["time"])
    at = np.flatnonzero(np.diff(t) == 0)
    return t[at], at


def bounce_times_exact(n, h0=1.0, g=9.81, e=0.7):
    """BouncingBall's bounce times in closed form: the first at sqrt(2 h0 / g), the k-th after
    it 2 e^k t1 later (the rebound speed e^k g t1, up and down)."""
    t1 = np.sqrt(2.0 * h0 / g)
    return t1 + np.concatenate([[0.0], np.cumsum(2.0 * t1 * e ** np.arange(1, n))])


@pytest.mark.parametrize("version", VERSIONS)
def test_state_events_bounce_times_exact_and_ten_times_closer_than_fmpy(version):
    """Issue 29 items 2 and 3: BouncingBall's bounces are roots of its event indicator h,
    located by CVODE; the row before a bounce and the row after it at the same time, the
    speed reversed by the FMU's event update (v -> -e v) and read again by the integrator."""
    fmu = FIXTURES / version / "BouncingBall.fmu"
    ours = cosim.simulate(fmu, fmi_type="ModelExchange")
    assert ours.status == "complete", ours.message
    times, at = bounces(ours)
    n = 8  # (the later bounces come closer than the output interval, and the ball comes to rest)
    assert len(times) >= n and ours.stats["events"] == len(times)
    ours_error = float(np.max(np.abs(times[:n] - bounce_times_exact(n))))
    assert ours_error < 1e-7, ours_error
    before, after = ours.values[at[:n]], ours.values[at[:n] + 1]
    assert np.all(np.abs(before["h"]) < 1e-6) and np.all(before["v"] < 0)
    assert np.allclose(after["v"], -0.7 * before["v"], rtol=1e-12, atol=0)
    # the rows between the events: the output grid (step 0.01) and no row lost
    grid = np.setdiff1d(ours["time"], times)
    assert np.allclose(grid, np.round(grid / 0.01) * 0.01, rtol=0, atol=1e-12) and grid[-1] == 3.0
    theirs_times, _ = bounces(fmpy.simulate_fmu(str(fmu), fmi_type="ModelExchange"))
    theirs_error = float(np.max(np.abs(theirs_times[:n] - bounce_times_exact(n))))
    assert ours_error * 10 <= theirs_error, (ours_error, theirs_error)


@pytest.mark.parametrize("version", VERSIONS)
def test_time_events_and_terminate_simulation(version):
    """Stair: a time event every second (nextEventTime; no states, no indicators): the counter
    k before t = k and k + 1 after it, at exactly t = k; the FMU ends the run at t = 9
    (terminateSimulation): "terminated", the rows up to there kept, the last as the Reference
    FMU's own CSV has it."""
    fmu = FIXTURES / version / "Stair.fmu"
    r = cosim.simulate(fmu, fmi_type="ModelExchange")
    assert r.status == "terminated" and "t = 9.0" in r.message and "terminateSimulation" in r.message, r.message
    times, at = bounces(r)
    assert list(times) == [float(k) for k in range(1, 10)]
    assert list(r["counter"][at]) == list(range(1, 10)) and list(r["counter"][at + 1]) == list(range(2, 11))
    grid = r.values[np.diff(r["time"], append=np.inf) > 0]  # one row per time (after its event)
    assert np.all(grid["counter"] == np.floor(grid["time"] + 1e-9) + 1)
    csv = np.genfromtxt(FIXTURES / version / "Stair_out.csv", delimiter=",", names=True)
    assert (r["time"][-1], r["counter"][-1]) == (csv["time"][-1], csv["counter"][-1]) == (9.0, 10)


def test_unknown_fmi_types_are_refused_and_me_runs_in_the_variable_step_mode(tmp_path):
    fmu = FIXTURES / "reference-fmi2" / "Dahlquist.fmu"
    with pytest.raises(SystemDescriptionError, match="'Hybrid' is not one of CoSimulation, ModelExchange"):
        cosim.simulate(fmu, fmi_type="Hybrid")
    # as the one ME component of a system: rtol/atol are the step control's there
    r = cosim.simulate(fmu, fmi_type="ModelExchange", variable_step=True, rtol=1e-4, atol=1e-4)
    assert r.status == "complete" and r["time"][-1] == 10.0
    assert np.max(np.abs(r["x"] - np.exp(-r["time"]))) < 1e-6
    shutil.rmtree(tmp_path, ignore_errors=True)


def test_model_class_by_version():
    md2 = fmpy.read_model_description(str(FIXTURES / "reference-fmi2" / "Dahlquist.fmu"))
    md3 = fmpy.read_model_description(str(FIXTURES / "reference-fmi3" / "Dahlquist.fmu"))
    assert model_class(md2) is Model2 and model_class(md3) is Model3


def cosim_cli(*args):
    return subprocess.run([sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True, timeout=300)


def test_command_line_fmi_type_model_exchange(tmp_path):
    fmu = FIXTURES / "reference-fmi3" / "VanDerPol.fmu"
    out = tmp_path / "vdp.csv"
    proc = cosim_cli("simulate", fmu, "--fmi-type", "ModelExchange", "--output-file", out)
    assert proc.returncode == 0, proc.stderr
    assert "as Model Exchange: 2001 rows, 0 events, CVODE rtol 1e-08, atol 1e-10" in proc.stdout
    rows = np.genfromtxt(out, delimiter=",", names=True)
    assert error("VanDerPol", rows) < 1e-5
    loose = cosim_cli("simulate", fmu, "--fmi-type", "ModelExchange", "--rtol", "1e-4", "--atol", "1e-6")
    assert loose.returncode == 0 and "CVODE rtol 0.0001, atol 1e-06" in loose.stdout


def test_command_line_runs_an_fmu_with_events_as_me(tmp_path):
    out = tmp_path / "bb.csv"
    fmu = FIXTURES / "reference-fmi2" / "BouncingBall.fmu"
    proc = cosim_cli("simulate", fmu, "--fmi-type", "ModelExchange", "--output-file", out)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"as Model Exchange: \d+ rows, 1\d events, CVODE", proc.stdout), proc.stdout
    rows = np.genfromtxt(out, delimiter=",", names=True)
    times, _ = bounces(rows)
    assert np.max(np.abs(times[:8] - bounce_times_exact(8))) < 1e-7
