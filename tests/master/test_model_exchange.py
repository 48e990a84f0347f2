"""Model Exchange FMUs, first part (issue 29 items 1 and 3): one FMU without events as ME.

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


@pytest.mark.parametrize("version", VERSIONS)
def test_event_indicators_are_refused_by_name(version):
    with pytest.raises(SystemDescriptionError, match=r"BouncingBall.fmu: has 1 event indicator\(s\): event indicators"):
        cosim.simulate(FIXTURES / version / "BouncingBall.fmu", fmi_type="ModelExchange")


def test_time_events_are_refused_by_name():
    # Stair: a time event every second (FMI 2.0: no event indicators, nextEventTime defined)
    fmu = FIXTURES / "reference-fmi2" / "Stair.fmu"
    with pytest.raises(SystemDescriptionError, match="time events"):
        cosim.simulate(fmu, fmi_type="ModelExchange")


def test_me_in_a_system_and_unknown_fmi_types_are_refused(tmp_path):
    fmu = FIXTURES / "reference-fmi2" / "Dahlquist.fmu"
    system = cosim.System([cosim.Component("a", fmu)])
    with pytest.raises(SystemDescriptionError, match="Model Exchange components in a system"):
        cosim.simulate(system, fmi_type="ModelExchange")
    with pytest.raises(SystemDescriptionError, match="'Hybrid' is not one of CoSimulation, ModelExchange"):
        cosim.simulate(fmu, fmi_type="Hybrid")
    with pytest.raises(SystemDescriptionError, match="the variable-step mode of a Model Exchange FMU"):
        cosim.simulate(fmu, fmi_type="ModelExchange", variable_step=True)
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
    assert "as Model Exchange: 2001 rows, CVODE rtol 1e-08, atol 1e-10" in proc.stdout
    rows = np.genfromtxt(out, delimiter=",", names=True)
    assert error("VanDerPol", rows) < 1e-5
    loose = cosim_cli("simulate", fmu, "--fmi-type", "ModelExchange", "--rtol", "1e-4", "--atol", "1e-6")
    assert loose.returncode == 0 and "CVODE rtol 0.0001, atol 1e-06" in loose.stdout


def test_command_line_refuses_what_me_does_not_do_yet():
    proc = cosim_cli("simulate", FIXTURES / "reference-fmi2" / "BouncingBall.fmu", "--fmi-type", "ModelExchange")
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "cosim: error: BouncingBall.fmu: has 1 event indicator(s): event indicators "
        "(Model Exchange (issue 29: not built yet))"
    ]
