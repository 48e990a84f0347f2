"""A single FMU as fmpy runs it (cosim.single_fmu): the DefaultExperiment,
the outputs recorded, plain names; fmpy's simulate_fmu on the Reference FMUs is the oracle (issue 19 item 5)."""

import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.util import read_csv

import cosim
from cosim import Component, System, SystemDescriptionError
from cosim.single_fmu import default_outputs, load_fmu

REF = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi2"
pytestmark = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")  # fmpy's scipy import
TOL = 1e-12


def cosim_cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "cosim", *map(str, args)], capture_output=True, text=True, timeout=300, cwd=cwd
    )


def max_difference(ours, theirs):
    """The largest |ours - fmpy| over fmpy's columns (time included), rows matched one to one."""
    assert len(ours) == len(theirs), (len(ours), len(theirs))
    worst = 0.0
    for name in theirs.dtype.names:
        a = np.asarray(ours[name], dtype=float)
        b = np.asarray(theirs[name], dtype=float)
        worst = max(worst, float(np.max(np.abs(a - b))) if len(a) else 0.0)
    return worst


def with_model_description(src, dest, edit):
    """A copy of the FMU ``src`` whose modelDescription.xml is ``edit(text)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dest, "w", zipfile.ZIP_DEFLATED) as zout:
        for info in zin.infolist():
            data = zin.read(info.filename)
            if info.filename == "modelDescription.xml":
                data = edit(data.decode("utf-8")).encode("utf-8")
            zout.writestr(info, data)
    return dest


MODELS = [
    "BouncingBall",
    "Dahlquist",
    "Feedthrough",
    "Resource",
    "VanDerPol",
    "Stair",
]  # its last row at t = 9 (issue 19 item 6)


@pytest.mark.parametrize("model", MODELS)
def test_a_reference_fmu_alone_is_fmpys_run(model):
    """cosim.simulate("X.fmu") with no settings: the DefaultExperiment, every output, plain
    names; equal to fmpy's simulate_fmu on the same grid (fmpy's columns: it leaves String
    outputs out)."""
    fmu = REF / f"{model}.fmu"
    res = cosim.simulate(fmu)
    assert res.status == ("terminated" if model == "Stair" else "complete"), res.message
    theirs = simulate_fmu(str(fmu), output_interval=res.settings["step_size"])
    assert set(theirs.dtype.names) <= set(res.columns)
    assert set(res.columns) - set(theirs.dtype.names) <= {"String_output"}
    assert max_difference(res, theirs) <= TOL


@pytest.mark.parametrize("model", ["BouncingBall", "Dahlquist", "Feedthrough", "Resource"])
def test_the_default_grid_is_fmpys(model):
    """Without settings both take the same communication grid (also where the FMU declares no
    stepSize: fmpy's auto_interval)."""
    fmu = REF / f"{model}.fmu"
    res = cosim.simulate(fmu)
    theirs = simulate_fmu(str(fmu))
    assert max_difference(res, theirs) <= TOL


def test_a_declared_step_size_is_taken_as_declared():
    """VanDerPol declares stepSize 0.01 over 20 s; fmpy doubles its grid to 0.02 (at most 1000
    steps), the master takes the declared step."""
    res = cosim.simulate(REF / "VanDerPol.fmu")
    assert res.settings["step_size"] == 0.01 and len(res) == 2001
    assert len(simulate_fmu(str(REF / "VanDerPol.fmu"))) == 1001


def test_the_experiment_comes_from_the_fmu():
    system = cosim.load_system(REF / "BouncingBall.fmu")
    assert isinstance(system, System) and [c.name for c in system.components] == ["BouncingBall"]
    assert (system.start_time, system.stop_time, system.step_size) == (0.0, 3.0, 0.01)
    assert system.single.experiment.tolerance is None and system.single.outputs == ("h", "v")
    res = cosim.simulate(system)
    assert (res.settings["start_time"], res.settings["stop_time"], res.settings["step_size"]) == (0.0, 3.0, 0.01)
    res = cosim.simulate(REF / "Feedthrough.fmu")  # stopTime="2", no startTime, no stepSize
    assert (res.settings["start_time"], res.settings["stop_time"], res.settings["step_size"]) == (0.0, 2.0, 0.004)


@pytest.mark.parametrize(
    "edit,settings,tolerance",
    [
        (lambda t: t.replace('stopTime="10" stepSize="0.1"', ""), (0.0, 1.0, 0.002), None),
        (
            lambda t: t.replace('startTime="0" stopTime="10" stepSize="0.1"', 'startTime="1" tolerance="1e-6"'),
            (1.0, 2.0, 0.002),
            1e-6,
        ),
        (
            lambda t: t.replace('<DefaultExperiment startTime="0" stopTime="10" stepSize="0.1"/>', ""),
            (0.0, 1.0, 0.002),
            None,
        ),
        (lambda t: t.replace('stepSize="0.1"', ""), (0.0, 10.0, 0.02), None),
    ],
    ids=["start-only", "start-tolerance", "no-experiment", "no-step"],
)
def test_what_the_fmu_leaves_out_is_what_fmpy_takes(tmp_path, edit, settings, tolerance):
    """Dahlquist with parts of its DefaultExperiment removed: start 0, stop start + 1 and
    fmpy's auto_interval step, as fmpy's simulate_fmu does; its grid is fmpy's."""
    fmu = with_model_description(REF / "Dahlquist.fmu", tmp_path / "Dahlquist.fmu", edit)
    res = cosim.simulate(fmu)
    got = (res.settings["start_time"], res.settings["stop_time"], res.settings["step_size"])
    assert got == pytest.approx(settings, rel=1e-15)
    theirs = simulate_fmu(str(fmu))
    assert max_difference(res, theirs) <= TOL
    assert cosim.load_system(fmu).tolerance == tolerance  # given to fmi2SetupExperiment


def test_fmpys_default_variables_without_outputs(tmp_path):
    """Without outputs fmpy records the continuous states; so does the master."""

    def no_outputs(text):
        text = text.replace(
            'description="the only state" causality="output"', 'description="the only state" causality="local"'
        )
        return re.sub(r"<Outputs>.*?</Outputs>", "", text, flags=re.S)

    from fmpy.simulation import _get_output_variables

    fmu = with_model_description(REF / "Dahlquist.fmu", tmp_path / "Dahlquist.fmu", no_outputs)
    md = read_model_description(str(fmu))
    assert default_outputs(md) == tuple(v.name for v in _get_output_variables(md)) == ("x",)
    for model in ("BouncingBall", "Dahlquist", "Feedthrough", "Resource", "Stair", "VanDerPol"):
        md = read_model_description(str(REF / f"{model}.fmu"))
        assert default_outputs(md) == tuple(v.name for v in _get_output_variables(md))
    res = cosim.simulate(fmu)
    assert res.columns == ["time", "x"]
    assert max_difference(res, simulate_fmu(str(fmu))) <= TOL


def test_plain_names_for_parameters_and_record():
    fmu = REF / "BouncingBall.fmu"
    res = cosim.simulate(fmu, parameters={"h": 2, "e": 0.5}, record=["der(v)", "h"], stop_time=2)
    assert res.columns == ["time", "h", "v", "der(v)"]
    theirs = simulate_fmu(
        str(fmu), start_values={"h": 2, "e": 0.5}, stop_time=2, output_interval=0.01, output=["h", "v", "der(v)"]
    )
    assert res["h"][0] == 2.0 and max_difference(res, theirs) <= TOL


@pytest.mark.parametrize(
    "kwargs,words",
    [
        ({"parameters": {"BouncingBall.h": 2}}, "named without the BouncingBall. prefix ('h')"),
        ({"parameters": {"nope": 2}}, "BouncingBall.fmu has no variable 'nope' (variables: "),
        ({"record": ["BouncingBall.v"]}, "recorded variable 'BouncingBall.v': a single FMU's variables"),
        ({"parameters": {"der(h)": 1}}, "der(h) (causality local) cannot be set"),
    ],
)
def test_plain_names_are_refused_by_name(kwargs, words):
    with pytest.raises(SystemDescriptionError) as info:
        cosim.simulate(REF / "BouncingBall.fmu", **kwargs)
    assert words in str(info.value)


def test_a_system_of_one_component_keeps_component_names():
    with System([Component("ball", REF / "BouncingBall.fmu")], stop_time=1.0, step_size=0.1) as system:
        res = cosim.simulate(system, parameters={"ball.h": 2}, record=["ball.h"])
    assert res.columns == ["time", "ball.h"] and res["ball.h"][0] == 2.0


def test_a_single_fmu_has_no_connections():
    system = load_fmu(REF / "BouncingBall.fmu")
    system.connections.append(cosim.Connection("BouncingBall.h", "BouncingBall.v"))
    with pytest.raises(SystemDescriptionError, match="one component and no connections"):
        cosim.simulate(system)


def test_bad_files_say_what_is_wrong(tmp_path):
    (tmp_path / "folder.fmu").mkdir()
    (tmp_path / "broken.fmu").write_text("not a zip archive")
    for path, words in (
        (tmp_path / "folder.fmu", "is a folder, not an .fmu file"),
        (tmp_path / "missing.fmu", "does not exist"),
        (tmp_path / "broken.fmu", "broken.fmu: is not a readable FMU: File is not a zip file"),
    ):
        with pytest.raises(SystemDescriptionError) as info:
            cosim.load_system(path)
        assert words in str(info.value), str(info.value)


# --- the command line ------------------------------------------------------------------------


def test_cli_simulate_a_single_fmu_writes_fmpys_columns(tmp_path):
    out = tmp_path / "ball.csv"
    proc = cosim_cli("simulate", REF / "BouncingBall.fmu", "--start-values", "h=2", "--output-file", out)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith("complete: simulated 0.0 to 3.0 in 300 steps")
    ours = read_csv(out)
    assert ours.dtype.names == ("time", "h", "v")
    theirs = simulate_fmu(str(REF / "BouncingBall.fmu"), start_values={"h": 2})
    assert max_difference(ours, theirs) <= TOL


@pytest.mark.slow
def test_cli_info_lists_variables_and_the_experiment():
    proc = cosim_cli("info", REF / "BouncingBall.fmu")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert "FMU BouncingBall.fmu (FMI 2.0" in out
    assert re.search(r"default experiment: start 0\.0, stop 3\.0, step 0\.01\b", out), out
    assert re.search(r"^  h +Real +output +continuous +1 +m ", out, re.M), out
    assert re.search(r"^  g +Real +parameter +fixed +-9\.81 +m/s2 +Gravity acting on the ball$", out, re.M), out
    assert "recorded by default: h, v" in out
    for repr_like in ("None", "'", "[", "{"):
        assert repr_like not in out, repr_like
    proc = cosim_cli("info", REF / "Feedthrough.fmu")
    assert re.search(r"step 0\.004 \(none declared: fmpy's auto_interval", proc.stdout), proc.stdout


@pytest.mark.slow
def test_cli_validate_a_single_fmu_and_a_broken_one(tmp_path):
    proc = cosim_cli("validate", REF / "Dahlquist.fmu")
    assert proc.returncode == 0 and proc.stdout.startswith("valid: Dahlquist.fmu"), proc.stdout + proc.stderr
    broken = tmp_path / "broken.fmu"
    broken.write_text("not a zip archive")
    proc = cosim_cli("validate", broken)
    assert proc.returncode == 2
    assert proc.stderr.strip() == "cosim: error: broken.fmu: is not a readable FMU: File is not a zip file"
    invalid = with_model_description(
        REF / "Dahlquist.fmu",
        tmp_path / "invalid.fmu",
        lambda t: t.replace('causality="parameter"', 'causality="banana"'),
    )
    proc = cosim_cli("validate", invalid)  # fmpy's schema errors, in one line
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert proc.stderr.startswith(
        "cosim: error: invalid.fmu: is not a readable FMU: Failed to validate modelDescription.xml: ERROR (line "
    ), proc.stderr
    assert "The value 'banana' is not an element of the set" in proc.stderr


def test_the_default_experiments_tolerance_reaches_the_fmu(fmus):
    """Reactor declares tolerance 1e-10 and integrates at the tighter of its parameter rtol and
    fmi2SetupExperiment's tolerance: alone (the tolerance given) with rtol 1e-3 it is the
    rtol 1e-10 run of a system (no tolerance given), not the rtol 1e-3 one."""
    fmu = fmus["Reactor"]
    assert cosim.load_system(fmu).tolerance == 1e-10
    alone = cosim.simulate(fmu, parameters={"rtol": 1e-3, "u": 0.5}, stop_time=2.0, step_size=1.0)

    def in_a_system(rtol):
        with System([Component("r", fmu)], stop_time=2.0, step_size=1.0) as system:
            return cosim.simulate(system, parameters={"r.rtol": rtol, "r.u": 0.5}, record=["r.w2"])["r.w2"]

    assert np.array_equal(alone["w2"], in_a_system(1e-10))
    assert not np.array_equal(alone["w2"], in_a_system(1e-3))


REF3 = Path(__file__).resolve().parents[1] / "fixtures" / "reference-fmi3"


@pytest.mark.parametrize("model", ["BouncingBall", "Dahlquist", "Feedthrough", "Stair", "StateSpace", "VanDerPol"])
def test_an_fmi3_reference_fmu_alone_is_fmpys_run(model):
    """The same for the FMI 3.0 Reference FMUs: cosim.simulate("X.fmu") with no settings equals
    fmpy's simulate_fmu on the same grid (fmpy leaves String outputs out, we record them; and
    Binary outputs, which the master does not exchange, are named in the system's warnings)."""
    fmu = REF3 / f"{model}.fmu"
    res = cosim.simulate(fmu)
    assert res.status == ("terminated" if model == "Stair" else "complete"), res.message
    theirs = simulate_fmu(str(fmu), output_interval=res.settings["step_size"])
    ours_columns = {c.split("[")[0] for c in res.columns}
    assert set(theirs.dtype.names) <= ours_columns | {"time"}
    for name in theirs.dtype.names:
        want = np.asarray(theirs[name], dtype=float).reshape(len(theirs), -1)
        cols = [c for c in res.columns if c == name or c.startswith(name + "[")]
        got = np.column_stack([np.asarray(res[c], dtype=float) for c in cols])
        assert got.shape == want.shape, name
        assert float(np.max(np.abs(got - want))) <= TOL, name
    if model == "Feedthrough":
        assert any("Binary_output is not recorded" in w for w in load_fmu(fmu).warnings)
