"""The FMI 3.0 set (pythonfmu3) from the same model classes as the FMI 2.0 set:
reproducible, valid for fmpy, the same metadata, and the same numbers bit for bit (the closed
loop in our master, a case study through the CLI, every FMU alone in fmpy).

Oracles: the FMI 2.0 FMUs built from the same sources (the traces must be identical, not close)
and fmpy's FMI 3.0 validation (issue 22)."""

import json
import subprocess
import sys
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from fmpy import read_model_description, simulate_fmu
from fmpy.validation import validate_fmu

import cosim
from cstr_cosim.fmu_build.build import FMUS, FMUS3, build_all, slave_script
from cstr_cosim.fmu_build.closed_loop import closed_loop_system

NAMES = list(FMUS)


def _md(path):
    return ET.fromstring(zipfile.ZipFile(path).read("modelDescription.xml"))


def test_the_fmi3_set_is_valid_for_fmpy(fmus3):
    for name in NAMES:
        assert validate_fmu(str(fmus3[name])) == [], name
        md = read_model_description(str(fmus3[name]))
        assert md.fmiVersion == "3.0" and md.coSimulation.modelIdentifier == name


def test_the_fmi3_build_is_reproducible_and_distinct_from_fmi2(fmus3, fmus, tmp_path):
    again = build_all(tmp_path, fmi=3)
    for name in NAMES:
        assert again[name].read_bytes() == fmus3[name].read_bytes(), name
        token = _md(fmus3[name]).get("instantiationToken")
        assert token.startswith("{") and token != _md(fmus[name]).get("guid"), name
        rules = zipfile.ZipFile(fmus3[name]).read("resources/fmi_guard.txt").decode()
        assert rules.startswith(f"guid {token}\n"), name


def test_slave_modules_are_distinct_per_fmu_and_version():
    """The first pythonfmu3 of a process imports every FMI 3.0 FMU's slave module by name."""
    names = [s.script for s in FMUS.values()] + [s.script for s in FMUS3.values()]
    libs = [s.lib for s in FMUS.values()] + [s.lib for s in FMUS3.values()]
    assert len(set(names)) == len(names) and len(set(libs)) == len(libs)
    for spec in FMUS3.values():  # pythonfmu3 finds the class by its class line
        line = [ln for ln in slave_script(spec).decode().splitlines() if ln.startswith("class ")]
        assert len(line) == 1 and "Fmi3Slave" in line[0], line


def _variables(root):
    out = {}
    fmi3 = root.get("fmiVersion") == "3.0"
    for sv in root.find("ModelVariables"):
        typed = sv if fmi3 else sv[0]
        kind = {"Real": "Float64", "Integer": "Int32"}.get(typed.tag, typed.tag)
        out[sv.get("name")] = (
            kind,
            sv.get("causality"),
            sv.get("variability"),
            sv.get("initial"),
            typed.get("start"),
            typed.get("min"),
            typed.get("max"),
            typed.get("unit"),
            sv.get("description"),
        )
    return out


def _dependencies(root):
    fmi3 = root.get("fmiVersion") == "3.0"
    variables = list(root.find("ModelVariables"))
    if fmi3:
        by_vr = {sv.get("valueReference"): sv.get("name") for sv in variables}

        def name(ref):
            return by_vr[ref]

        def key(u):
            return u.get("valueReference")

        outputs = [(u.tag, u) for u in root.find("ModelStructure")]
    else:

        def name(ref):
            return variables[int(ref) - 1].get("name")

        def key(u):
            return u.get("index")

        outputs = [
            ({"Outputs": "Output", "InitialUnknowns": "InitialUnknown"}[g.tag], u)
            for g in root.find("ModelStructure")
            for u in g
        ]
    return {(tag, name(key(u))): sorted(name(d) for d in u.get("dependencies").split()) for tag, u in outputs}


def _without_model_exchange(deps3, states):
    """The FMI 3.0 dependencies without what Model Exchange adds: the derivatives' entries and
    the continuous states among an output's knowns (FMI 2.0 has no states: co-simulation only)."""
    return {key: [d for d in ds if d not in states] for key, ds in deps3.items() if not key[1].startswith("der(")}


def test_both_versions_declare_the_same_variables_and_dependencies(fmus, fmus3):
    for name in NAMES:
        md2, md3 = _md(fmus[name]), _md(fmus3[name])
        v2, v3 = _variables(md2), _variables(md3)
        assert v3.pop("time")[1] == "independent"  # FMI 3.0 asks for one
        by_vr = {sv.get("valueReference"): sv.get("name") for sv in md3.find("ModelVariables")}
        states = {by_vr[sv.get("derivative")] for sv in md3.find("ModelVariables") if sv.get("derivative")}
        for state in states:  # FMI 3.0 Model Exchange: der(x) of each continuous state
            assert v3.pop(f"der({state})")[:4] == ("Float64", "local", "continuous", "calculated"), name
        assert (md3.find("ModelExchange") is not None) == bool(states), name
        assert v2 == v3, name
        assert _dependencies(md2) == _without_model_exchange(_dependencies(md3), states), name
        assert md2.get("description") == md3.get("description")
        d2, d3 = md2.find("DefaultExperiment").attrib, md3.find("DefaultExperiment").attrib
        assert d2 == d3, name


@pytest.mark.slow
@pytest.mark.parametrize(
    "controller,extra", [("Controller", {}), ("LinearController", {}), ("Controller", {"sensor": True})]
)
def test_the_closed_loop_of_fmi3_fmus_equals_the_fmi2_one_bit_for_bit(fmus, fmus3, controller, extra):
    results = []
    for fmu_set in (fmus, fmus3):
        system = closed_loop_system(
            fmu_set["Reactor"].parent, controller=controller, reference=True, stop_time=3.0, step_size=1e-3
        )
        if extra.get("sensor"):
            from cstr_cosim.fmu_build.closed_loop import wiring

            d = fmu_set["Reactor"].parent
            system = wiring(
                {
                    "reactor": d / "Reactor.fmu",
                    "controller": d / f"{controller}.fmu",
                    "sensor": d / "Sensor.fmu",
                    "reference": d / "Reference.fmu",
                },
                "loop",
                3.0,
                1e-3,
            )
        params = {
            "reference.kind": 2,
            "reference.w2d_start": 0.2,
            "reference.w2d_end": 0.6,
            "reference.t_start": 0.5,
            "reference.duration": 1.0,
            "reactor.w1_0": 0.3,
        }
        if extra.get("sensor"):
            params.update({"sensor.noise_std": 0.01, "sensor.seed": 7})
        res = cosim.simulate(system, parameters=params)
        assert res.status == "complete", res.message
        results.append(res)
    a, b = results
    assert a.columns == b.columns and len(a) == len(b) == 3001
    for col in a.columns:
        assert np.array_equal(a[col], b[col]), col
    assert np.ptp(a["reactor.w2"]) > 0.1  # something happened


@pytest.mark.parametrize(
    "name,inputs,outputs",
    [
        ("Reactor", {"u": 0.4}, ["w1", "w2"]),
        ("Reference", {"kind": 2, "t_start": 0.2, "duration": 0.5}, ["w2d", "w2d_der", "w2d_der2"]),
        ("Sensor", {"noise_std": 0.1, "seed": 3, "w1": 0.25}, ["w1_meas", "w2_meas"]),
    ],
)
def test_each_fmu_alone_in_fmpy_is_the_same_in_both_versions(fmus, fmus3, name, inputs, outputs):
    runs = [
        simulate_fmu(
            str(s[name]), stop_time=1.0, step_size=0.01, output_interval=0.01, start_values=inputs, output=outputs
        )
        for s in (fmus, fmus3)
    ]
    for col in outputs:
        assert np.array_equal(runs[0][col], runs[1][col]), col


@pytest.mark.slow
def test_cli_run_fmi3_writes_the_same_trace(tmp_path):
    traces = []
    for fmi in ("2", "3"):
        out = tmp_path / f"fmi{fmi}"
        done = subprocess.run(
            [sys.executable, "-m", "cstr_cosim", "run", "case1", "--fmi", fmi, "--artifacts", str(out)],
            capture_output=True,
            text=True,
            cwd=tmp_path,
        )
        assert done.returncode == 0, done.stderr
        traces.append((out / "results" / "case1.csv").read_bytes())
        doc = json.loads((out / "results" / "case1.json").read_text())
        assert doc["fmi_version"] == f"{fmi}.0"  # the run says which set it ran on
        folder = "fmus" if fmi == "2" else "fmus3"  # and so does the report
        assert (
            f"co-simulations of the FMUs in `artifacts/{folder}/` (FMI {fmi}.0) with" in (out / "report.md").read_text()
        )
    assert (tmp_path / "fmi3" / "fmus3" / "Reactor.fmu").is_file()
    assert traces[0] == traces[1]
