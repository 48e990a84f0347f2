"""SSP 2.0 in OMSimulator 3 itself (its host venv, tests/support/host_venvs.py; skipped
where it is absent): it runs our SSP 2.0 as our Gauss-Seidel master does, and what it writes
today is still the committed fixtures/omsimulator3/*.ssd (but for its time stamp) (issue 19 item 2)."""

import re
import zipfile
from pathlib import Path


import cosim
from cosim.ssp import save_ssp
from support.ssp_tools import AGREEMENT, HOSTS, NAMES, case2_ssp, complaints, compare, read_rows, run_host

OMS3 = Path(__file__).resolve().parents[1] / "fixtures" / "omsimulator3"
REF = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"


def test_omsimulator_runs_our_ssp_2_0_as_our_gauss_seidel_master_does(fmus, tmp_path):
    one = case2_ssp(fmus, tmp_path / "case2.ssp", 0.1)
    system = cosim.load_system(one)
    two = save_ssp(system, tmp_path / "case2_v2.ssp", version="2.0")
    system.close()
    assert b'version="2.0"' in zipfile.ZipFile(two).read("SystemStructure.ssd")
    out, log = run_host(
        "omsimulator", [HOSTS / "run_omsimulator.py", two, 10.0, tmp_path / "oms.csv", *NAMES], tmp_path
    )
    assert "fixed step: 0.1" in out and complaints(log) == []
    rows = read_rows((tmp_path / "oms.csv").read_text())
    gauss_seidel = compare(rows, two, "gauss-seidel")
    assert max(gauss_seidel.values()) < AGREEMENT, gauss_seidel  # measured 3.6e-15 (controller.u)
    jacobi = compare(rows, two, "jacobi")
    assert max(jacobi.values()) > 1e-4, jacobi  # it is Gauss-Seidel, not Jacobi


def test_omsimulator_runs_our_fmi3_fmus_from_an_ssp_2_0_as_our_master_does(fmus3, tmp_path):
    """Issue 22: the FMI 3.0 set in SSP 2.0 (paper case 2, h = 0.1). OMSimulator 3.0.0-158
    reads an FMI 3.0 ModelStructure the FMI 2.0 way (it looks for an ``InitialUnknowns`` element
    and takes dependencies as 1-based indices: Values.cpp and ComponentFMU3CS.cpp at 6287cf42),
    so there every initial unknown of an FMI 3.0 FMU depends on every input: a false algebraic
    loop between reactor and controller ("Alg. loop (size 3/7)"), which its default solver,
    KINSOL, gives up on for want of directional derivatives (measured: initialization fails).
    With its fixed-point loop solver the loop is one evaluation (w1, w2 do not depend on u), and
    the trace is our Gauss-Seidel run's (measured 3.6e-15, controller.u)."""
    one = case2_ssp(fmus3, tmp_path / "case2_fmi3.ssp", 0.1)
    system = cosim.load_system(one)
    two = save_ssp(system, tmp_path / "case2_fmi3_v2.ssp", version="2.0")
    system.close()
    out, log = run_host(
        "omsimulator",
        [HOSTS / "run_omsimulator.py", "--algLoopSolver=fixedpoint", two, 10.0, tmp_path / "oms.csv", *NAMES],
        tmp_path,
    )
    assert "fixed step: 0.1" in out and "Loading FMI version 3" in log and complaints(log) == []
    rows = read_rows((tmp_path / "oms.csv").read_text())
    gauss_seidel = compare(rows, two, "gauss-seidel")
    assert max(gauss_seidel.values()) < AGREEMENT, gauss_seidel


def _without_stamp(text):
    return re.sub(r' generationDateAndTime="[^"]*"', "", text)


def test_omsimulator_still_writes_the_committed_fixtures(tmp_path):
    run_host("omsimulator", [OMS3 / "make_fixtures.py", REF, tmp_path], tmp_path)
    for name in ("fmus", "nofmu"):
        fresh = zipfile.ZipFile(tmp_path / f"{name}.ssp").read("SystemStructure.ssd").decode()
        assert _without_stamp(fresh) == _without_stamp((OMS3 / f"{name}.ssd").read_text()), name


def test_omsimulator_runs_our_model_exchange_ssp_on_its_cvode(fmus3, tmp_path):
    """Issue 29 item 4: artifacts/ssp/CSTRClosedLoopME.ssp (paper case 1) in OMSimulator 3: the
    ME components name the CVODE solver the SSP declares (``cosim_me``, our relative tolerance),
    so OMSimulator makes them one strongly coupled system on its CVODE (its false algebraic loop
    of FMI 3.0 FMUs needs the fixed-point loop solver, as above). Measured: OMSimulator 1.1e-6
    from the closed form (its CVODE's own step and absolute tolerance), our master 2.3e-9."""
    from cstr_cosim.fmu_build.closed_loop import build_closed_loop_me_ssp
    from cstr_sfl.parameters import ControllerParameters, PlantParameters
    from cstr_sfl.references import closed_form
    from cstr_sfl.trajectories import make_reference

    ssp = build_closed_loop_me_ssp(fmus3["Reactor"].parent, tmp_path / "CSTRClosedLoopME.ssp")
    out, log = run_host(
        "omsimulator",
        [HOSTS / "run_omsimulator.py", "--algLoopSolver=fixedpoint", ssp, 10.0, tmp_path / "oms.csv", *NAMES],
        tmp_path,
    )
    assert "Final Statistics for 'model.root'" in out + log and complaints(log) == []  # CVODE's statistics
    rows = read_rows((tmp_path / "oms.csv").read_text())
    ours = cosim.simulate(ssp)
    plant = PlantParameters(1.0, 1.0, 0)
    t = ours.values["time"]
    exact = closed_form(plant, ControllerParameters(plant, -2.0, -3.0), (0.1, 0.1), t, make_reference(0, value=0.0))
    assert len(rows["time"]) == len(t)
    for name in ("w1", "w2"):
        assert max(abs(a - b) for a, b in zip(rows[f"reactor.{name}"], getattr(exact, name))) < 1e-5
        assert max(abs(a - b) for a, b in zip(ours.values[f"reactor.{name}"], getattr(exact, name))) < 1e-7
